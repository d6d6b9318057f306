"""The environment under other interfaces: `gymnasium` (gym-soccer's tasks through
Gymnasium) and `hfo_server` (the real HFO server through its own Python API)."""
