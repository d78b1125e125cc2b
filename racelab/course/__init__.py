"""The course layer: chapter configuration, quick mode, exercise grading and notebook helpers.

Nothing in the simulator, the controllers or the agents imports this package.
"""
