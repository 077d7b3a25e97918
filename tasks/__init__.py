"""modarm's built-in tasks, installed as the package ``modarm_tasks`` (entry points ``modarm.tasks``)."""
