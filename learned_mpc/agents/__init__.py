"""Deep agents: DQN / DQN-MPC (:mod:`.dqn`) and DDPG / DDPG-MPC (:mod:`.ddpg`) on one value-agent base
(:mod:`.base`: the update skeleton, target networks, checkpoints, the agents' own torch generators) and the
shared model-based target (:mod:`.common`). Import the submodules; this package imports nothing heavy."""
