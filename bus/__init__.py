"""The wire: key expressions, message schemas and (later) Zenoh sessions.

Only this package imports zenoh, and only in the modules that open sessions;
:mod:`bus.keys` and :mod:`bus.messages` are pure so that the simulator and
the log tools can share them without a network stack.
"""
