"""The packing core: container heightmaps, sequences, stability rules, candidates, reward and
the structured Gymnasium environment. Pure numpy; no rclpy."""
