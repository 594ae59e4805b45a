"""The two ways to run a platoon: in-process (one numpy loop) and multi-process
(bridge + agents)."""
