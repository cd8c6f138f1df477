"""MuJoCo Playground's DeepMind Control Suite tasks (on MJX's JAX implementation) as pgsd tasks,
scored by Playground's own episode return. See docs/tasks/playground.md."""
