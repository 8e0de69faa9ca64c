"""Imports OpenSim for the cross-check scripts, or exits 2 saying how to install it.

The Rust tests read exit status 2 as "OpenSim is missing" and fail with that message: a
cross-check must not pass silently where it could not run.
"""
import sys

try:
    import opensim
except ImportError as e:
    print(f"OPENSIM NOT AVAILABLE: {e}. Install it with `pip install opensim`.", file=sys.stderr)
    sys.exit(2)
