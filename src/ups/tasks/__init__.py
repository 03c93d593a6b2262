"""Tasks: environments, scripted experts, narrators, instructions and outcome templates."""
