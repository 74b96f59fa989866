"""Subcommand groups of ``vtac``.

Each module here defines ``register(subparsers)``, which adds its subcommand(s)
with ``set_defaults(func=...)``; :mod:`vtac.cli` discovers the modules, so a new
group is a new file and nothing else changes.
"""
