"""The environment under other interfaces: `gymnasium` (gym-soccer's tasks through Gymnasium)."""
