"""`pyclog validate` as a module: ``python -m pyclog.validate [options]`` runs pyclog.validation.cli.main
(the checks and the report live in the package pyclog/validation/). The engine's precision warnings
about the checks' own float32 scenes are summed up in one note."""

from pyclog.hopper.precision_note import noted_precision_warnings


def main(argv=None) -> int:
    from pyclog.validation.cli import main as validate_main

    with noted_precision_warnings("the float32 checks' own scenes"):
        return validate_main(argv)


__all__ = ["main"]

if __name__ == "__main__":
    raise SystemExit(main())
