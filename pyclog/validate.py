"""`pyclog validate` as a module: ``python -m pyclog.validate [options]`` runs pyclog.validation.cli.main
(the checks and the report live in the package pyclog/validation/)."""

from pyclog.validation.cli import main

__all__ = ["main"]

if __name__ == "__main__":
    raise SystemExit(main())
