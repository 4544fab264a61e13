"""One module per scene file format, each with ``NAME``, ``EXTENSIONS``, ``sniff(head, size)``,
``read(path)`` and ``write(scene, f)``; ``sago_core.scene.io`` holds the registry."""
