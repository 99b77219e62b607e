"""Helpers any test may use (servers started as subprocesses, killed by PID)."""
