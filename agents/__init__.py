"""agents: torch networks, buffers, noise, learners (``fedmarl.agents.learners``), the inference-only
policy (``fedmarl.agents.policy``), checkpoints (``fedmarl.agents.checkpoint``) and the UAV process loop."""
