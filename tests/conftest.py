"""Shared pytest setup. Helper modules that live next to the tests (``planner_synthetic``) are importable
because ``[tool.pytest.ini_options] pythonpath`` in pyproject.toml puts ``tests/`` on ``sys.path``; tests that
build a SAPIEN/ManiSkill simulator carry the ``sim`` marker (``pytest -m "not sim"`` skips them)."""
