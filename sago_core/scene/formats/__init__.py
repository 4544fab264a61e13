"""One module per scene file format, each with ``NAME``, ``EXTENSIONS``, ``MAX_SH_DEGREE``,
``KEEPS_EXTRAS``, ``sniff(head, size)``, ``read(path)`` and ``write(scene, f)``; ``sago_core.scene.io``
holds the registry."""
