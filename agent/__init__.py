"""The robot's onboard runtime: configuration, controller, guard, link, loop."""
