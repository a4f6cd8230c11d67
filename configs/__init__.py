"""The experiment files of the built-in tasks, one YAML each (and own_data.yaml, a template).

This folder is the package `mil_tune.configs` (pyproject maps it there), so that `pip install .` ships the
files and `mil_tune.config` finds them through importlib.resources, installed or editable alike.
"""
