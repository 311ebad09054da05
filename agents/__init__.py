"""agents: torch networks, buffers, noise, learners (``agents.learners``), the inference-only
policy (``agents.policy``), checkpoints (``agents.checkpoint``) and the UAV process loop."""
