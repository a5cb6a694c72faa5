"""Fuzzing the daemon's trust boundary: every input another process or person can hand it.

`surfaces` names each surface (MAVLink frames on the autopilot and GCS links, `sensor` payloads, map
selectors, `cmd` payloads, the config loader), the inputs that probe it and the property it must keep:
a parsed value, or the project's own rejection with a reason; never another exception. The tests run
each surface on a short, deterministic budget (`CI`); `benchmarks/fuzz.py` runs them long, by hand.
"""
