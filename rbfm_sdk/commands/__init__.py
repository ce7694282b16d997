"""CLI verbs, one module each (``HELP``, ``add_arguments``, ``run``)."""
