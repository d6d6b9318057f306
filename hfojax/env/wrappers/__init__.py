"""The environment under other libraries' interfaces: `gymnasium` (gym-soccer's tasks)."""
