"""Subcommands of ``irld-ros``; each module has ``register(subparsers)``.

A module is listed in :data:`COMMANDS` in ``irld_ros.cli``; its ``register`` adds one
parser and sets ``func`` to a callable taking the parsed args and returning an exit code.
"""
