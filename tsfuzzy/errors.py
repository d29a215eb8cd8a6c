"""Errors of the toolchain and the command-line exit code each one maps to.

Every stage raises one of these at its public boundary; the command-line entry points turn them into
a one-paragraph message on stderr and the exit code of docs/design.md:

====  ==========================================================
code  meaning
====  ==========================================================
0     success
2     bad model file or option (:class:`ModelError`)
3     design infeasible or certificate failed (:class:`DesignError`)
4     code generation or compilation failed (:class:`CodegenError`)
====  ==========================================================
"""
from __future__ import annotations


class ToolchainError(Exception):
    """Base class: an error the user can act on. ``exit_code`` is what the CLI returns."""

    exit_code = 1

    def __init__(self, message: str, *, where: str | None = None):
        self.where = where
        super().__init__(f"{where}: {message}" if where else message)


class ModelError(ToolchainError, ValueError):
    """The model file, one of its fields, or a command-line option is wrong (exit 2).

    ``where`` names the file and field, e.g. ``models/two_link.toml: robot.links[1].mass``.
    """

    exit_code = 2


class DesignError(ToolchainError):
    """The LMIs are infeasible, the solver failed, or the certificate does not hold (exit 3)."""

    exit_code = 3


class CodegenError(ToolchainError):
    """Code generation, compilation or the C harness failed (exit 4)."""

    exit_code = 4
