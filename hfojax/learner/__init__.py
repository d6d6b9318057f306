"""The learner: the paper's learning system, one seed, as pure functions (PureJaxRL style).

`config` (every hyperparameter), `presets` (the agents and presets), `networks`, `ddpg`
(parametrised-action DDPG), `curiosity` (the novelty model), `schedules`
(exploration), `staging` (Monte Carlo returns before replay), `replay` (FIFO and
RMR rings), `train` (`make_train`: one iteration, one scan) and `evaluation`
(greedy test episodes). It imports the environment, never the run machinery.
"""
