"""The run directory: N seeds of one config trained in compiled chunks, on disk.

It resumes to the same bits after a stop, verifies what it reads, refuses what
cannot fit, and shards seeds over devices. It imports the learner and the
environment, never the study.
"""
