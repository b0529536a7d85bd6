"""One module per process of the distributed runtime (issue 3)."""
