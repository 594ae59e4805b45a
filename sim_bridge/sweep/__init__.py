"""platoon-sweep: many in-process runs over a grid of parameters, seeds and courses."""
