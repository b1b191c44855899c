"""service: the grasp-planning service and the tools around planner_core (CLI, demo)."""
