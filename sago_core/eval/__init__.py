"""The benchmarks behind ``sago eval``: the engine scored against references.

- :mod:`.generated`: generated scenes with ground-truth labels (``sago eval``);
- :mod:`.real`: real captures with hand-made references (``sago eval --real``, ``--noc``);
- :mod:`.composite`: touching objects from the real captures, on pedestals and grounds
  (``sago eval --real --composite``): the scene builder and its scoring;
- :mod:`.data`: where the captures and references lie (``$SAGO_SHARED_DATA``).

Nothing is imported here: each module loads what it needs.
"""
