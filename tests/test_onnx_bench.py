"""``run_bench`` / ``sago bench segmenter`` on stand-in graphs: a table of encoder and decoder ms."""

from __future__ import annotations

import re

import pytest

pytest.importorskip("onnxruntime")
pytest.importorskip("onnx")

import onnx_graphs as og  # noqa: E402
from benchmarks.segmenter import run_bench  # noqa: E402
from sago_core.cli.main import main  # noqa: E402


def _rows(text: str) -> list[list[float]]:
    return [[float(v) for v in line.split()[1:] if v != "-"] for line in text.splitlines() if re.match(r"^\s+\d+\s", line)]


def test_run_bench_times_each_view(tmp_path):
    text = run_bench(og.make_folder(tmp_path / "sam2", "sam2"), n_views=2, size=128)
    assert "segmenter: sam2" in text and "CPUExecutionProvider" in text
    assert "encoder_ms" in text and "decoder_ms" in text
    rows = _rows(text)
    assert len(rows) == 2 and all(len(r) == 3 and min(r) > 0 for r in rows)


def test_run_bench_video_modules_include_memory_timings(tmp_path):
    folder = og.make_folder(tmp_path / "video", "sam2-video")
    og.make_folder(folder, "grounding-dino")  # a detector beside it: text timing is reported too
    text = run_bench(folder, n_views=2, size=96)
    assert "mem_attn_ms" in text and "mem_enc_ms" in text
    rows = _rows(text)
    assert len(rows[0]) == 4 and len(rows[1]) == 5  # no memory to attend to in the first view
    assert re.search(r"text \(Grounding DINO, .*\): \d+ ms per phrase", text)


def test_cli_bench_segmenter(tmp_path, capsys):
    folder = og.make_folder(tmp_path / "sam1", "sam1")
    assert main(["bench", "segmenter", "--models", str(folder), "--views", "1", "--size", "64"]) == 0
    assert "segmenter: sam1" in capsys.readouterr().out
    assert main(["bench", "segmenter", "--models", str(tmp_path / "none")]) == 2
    assert "models folder not found" in capsys.readouterr().err


def test_run_bench_with_only_a_text_detector(tmp_path):
    text = run_bench(og.make_folder(tmp_path / "dino", "grounding-dino"), n_views=1, size=64)
    assert text.startswith("segmenter: none") and "ms per phrase" in text
