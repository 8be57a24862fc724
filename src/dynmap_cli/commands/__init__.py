"""The commands behind ``dynmap`` (cli.py parses, a command calls the library and returns its result).

A command module imports library modules only (``mapping``, ``core``, ``io``, ``bags``, ``config`` ...),
never another command module; docs/architecture.md and tests/test_architecture.py.
"""
