"""Deep agents: DQN / DQN-MPC and DDPG / DDPG-MPC (import the submodules; this package imports nothing heavy)."""
