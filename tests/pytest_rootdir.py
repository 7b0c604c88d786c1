"""pytest plugin (loaded from pytest.ini with ``-p tests.pytest_rootdir``).

The repo root is the add-on package: its ``__init__.py`` imports bpy. pytest 8+ collects a
directory holding an ``__init__.py`` as a Package and imports that file before any test, which
would put bpy into every core test run. Collect the root as a plain directory instead. (A
conftest.py cannot do this: conftests are imported as modules of the package they sit in.)
"""
import pathlib

import pytest

_ROOT = pathlib.Path(__file__).resolve().parent.parent


def pytest_collect_directory(path, parent):
    if path == _ROOT:
        return pytest.Dir.from_parent(parent, path=path)
    return None
