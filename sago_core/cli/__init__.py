"""The ``sago`` command line."""
