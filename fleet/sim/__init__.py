"""The in-process simulator, its link model, the vehicle controller it shares with the vehicle process, and replay."""
