"""The run directory: N seeds of one config trained in compiled chunks, on disk.

It resumes to the same bits after a stop, verifies what it reads, refuses what
cannot fit, and shards seeds over devices. `run` trains (`Run`); `files`,
`checksums`, `config_record`, `metrics`, `checkpoints` and `selection` keep a run
directory's files; `memory` sizes a run, `progress` reports on it and `evaluation`
tests it. It imports the learner and the environment, never the study.
"""
