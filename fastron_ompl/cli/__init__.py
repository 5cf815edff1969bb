"""The ``fastron-ompl`` command line: :mod:`fastron_ompl.cli.main` and one module per sub-command."""
