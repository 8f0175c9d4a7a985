"""Helpers the test modules share: in-memory flights, fleet configs, observers, the command line.

Importable as ``support`` because ``tests/conftest.py`` puts ``tests/`` on ``sys.path`` (see there).
"""
