"""The DQN placement agent: Q-network, replay, config, training loop, policy, bench."""
