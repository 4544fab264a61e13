"""``sago bench segment`` on the small demo scene: per-phase times and render counts per interaction."""

import re

from sago_core.cli.main import main


def test_bench_segment_reports_phases_and_renders(capsys):
    assert main(["bench", "segment", "--presets", "demo", "--prompts", "click"]) == 0
    out = capsys.readouterr().out
    rows = [line for line in out.splitlines() if re.match(r"\s+\w+\s+click\s+\d", line)]
    assert len(rows) == 4  # the demo scene's four targets
    for line in rows:
        total, render, segment, filt, plan = (float(x) for x in line.split()[2:7])
        assert total > 0 and render > 0 and abs(total - (render + segment + filt + plan)) <= 3
        renders = int(re.search(r"\s(\d+) \(", line).group(1))
        assert renders >= 5 and "512x512" in line  # the prompt view at the working resolution
    med = re.search(r"demo run 1: median over 4 interactions .*total (\d+) ms.*renders (\d+)", out)
    assert med is not None


def test_bench_segment_rejects_unknown_presets_and_prompts(capsys):
    assert main(["bench", "segment", "--presets", "nowhere"]) == 2
    assert "--presets" in capsys.readouterr().err
    assert main(["bench", "segment", "--presets", "demo", "--prompts", "lasso"]) == 2
