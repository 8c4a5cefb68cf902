"""Subcommands of the ``acvstereo`` CLI, one module each (see ``acvstereo.cli``)."""
