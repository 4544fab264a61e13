"""sago's benchmarks, beside the library: each times a part of it or the app as a user feels it, and is a
subcommand of ``sago bench`` (:mod:`.cli`, added to the ``sago`` command through the ``sago.commands``
entry point).

- :mod:`.render`: render() on generated scenes;
- :mod:`.segment`: one segment() interaction, per phase;
- :mod:`.segmenter`: the ONNX segmenter models' encoder and decoder;
- :mod:`.formats`: saving and loading every scene format;
- :mod:`.app`: the web app in headless Chromium (load, move, click, gizmo release);
- :mod:`.scale`: prepare, click, box, memory and app load on scenes of millions of Gaussians;
- :mod:`.browser`: the Playwright driver that :mod:`.app` and the browser tests use.

The accuracy benchmarks (``sago eval``) are the library's own: ``sago_core.eval``.
"""
