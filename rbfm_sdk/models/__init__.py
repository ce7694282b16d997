"""Planner (auto-regressive motion diffusion) and tracker (BFM transformer) networks."""
