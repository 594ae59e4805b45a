"""The two ways to run a platoon: in-process (one numpy loop), multi-process (bridge + agents)."""
