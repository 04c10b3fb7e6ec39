"""aeframe's built-in plugins. They are registered through entry points in aeframe's
``pyproject.toml``, exactly as a third-party package would register its own."""
