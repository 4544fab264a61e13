"""Every reader, fed random bytes or mutated real headers, either loads a scene or raises
SceneFormatError: never another exception, a hang or a huge allocation."""

from __future__ import annotations

import gzip
import io
import re
import struct
import warnings
import zipfile

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from _formats_factory import random_scene
from sago_core.errors import SceneFormatError
from sago_core.eval.data import shared_data_dir
from sago_core.scene.formats import _ply, spz
from sago_core.scene.io import load_scene, save_scene

SUFFIXES = [".ply", ".compressed.ply", ".splat", ".spz", ".sog", "meta.json", ".bin"]
PREFIXES = [
    b"",
    b"ply\n",
    b"ply\nformat binary_little_endian 1.0\nelement vertex 3\n",
    b"ply\nformat ascii 1.0\nelement chunk 1\n",
    struct.pack("<II", spz.MAGIC, 4),
    struct.pack("<II", spz.MAGIC, 3),
    b"\x1f\x8b\x08\x00",
    b"PK\x03\x04",
    b'{"version":2,"count":3,"means":{"mins":[0,0,0],"maxs":[1,1,1]},"quats":{},',
]
FUZZ = settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _load_or_format_error(path) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            scene = load_scene(path)
        except SceneFormatError as e:
            assert str(path) in str(e)  # every message names the file
            return
    assert scene.n > 0


@pytest.fixture(scope="module")
def seeds(tmp_path_factory):
    """Small valid files of every format, plus the headers of the real files when they are present."""
    d = tmp_path_factory.mktemp("seeds")
    out = []
    scene = random_scene(40, degree=1, extras=True)
    for name in ("s.ply", "s.compressed.ply", "s.splat", "s.spz"):
        save_scene(scene, d / name)
        out.append((name, (d / name).read_bytes()))
    out.append(("raw.spz", gzip.decompress(out[-1][1])))  # an ungzipped NGSP body
    save_scene(scene, d / "s.sog")
    out.append(("s.sog", (d / "s.sog").read_bytes()))
    with zipfile.ZipFile(d / "s.sog") as z:  # meta.json first, so header mutations reach the JSON
        entries = [(n, z.read(n)) for n in ["meta.json"] + [n for n in z.namelist() if n != "meta.json"]]
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as z:
        for n, blob in entries:
            z.writestr(n, blob)
    out.append(("meta_first.sog", buf.getvalue()))
    out.append(("meta.json", entries[0][1]))
    header = _ply.read_header(d / "s.ply")
    rows = _ply.read_elements(d / "s.ply", header)["vertex"]
    text = out[0][1][: header.body_offset].replace(b"binary_little_endian", b"ascii")
    out.append(("ascii.ply", text + b"\n".join(b" ".join(str(v).encode() for v in r) for r in rows.tolist())))
    data = shared_data_dir()
    for name, keep in (("tile_sh3_1971.ply", 40_000), ("guitar.compressed.ply", 40_000), ("biker.spz", 4_000)):
        if (data / name).exists():
            out.append((name, (data / name).read_bytes()[:keep]))
    statue = data / "statues" / "massa.sog"
    if statue.exists():  # truncated: the central directory is gone
        out.append(("massa.sog", statue.read_bytes()[:40_000]))
    return out


@FUZZ
@given(prefix=st.sampled_from(PREFIXES), body=st.binary(max_size=3000), suffix=st.sampled_from(SUFFIXES))
def test_random_bytes(tmp_path_factory, prefix, body, suffix):
    path = tmp_path_factory.getbasetemp() / f"random{suffix}"
    path.write_bytes(prefix + body)
    _load_or_format_error(path)


@FUZZ
@given(data=st.data())
def test_mutated_headers(seeds, tmp_path_factory, data):
    name, content = data.draw(st.sampled_from(seeds), label="seed")
    content = bytearray(content)
    kind = data.draw(st.sampled_from(["bytes", "numbers", "truncate"]), label="mutation")
    if kind == "bytes":
        for _ in range(data.draw(st.integers(1, 8))):
            at = data.draw(st.integers(0, min(len(content), 1200) - 1))
            content[at] = data.draw(st.integers(0, 255))
    elif kind == "numbers":  # rewrite counts and sizes in the header text or the binary header
        text = bytes(content[:1200])
        digits = [m.span() for m in re.finditer(rb"\d+", text)]
        if digits and content[:3] == b"ply":
            a, b = data.draw(st.sampled_from(digits))
            content[a:b] = str(data.draw(st.integers(0, 2**40))).encode()
        else:
            at = data.draw(st.integers(0, max(0, min(len(content), 140) - 4)))
            content[at : at + 4] = struct.pack("<I", data.draw(st.integers(0, 2**32 - 1)))
    else:
        content = content[: data.draw(st.integers(0, len(content)))]
    path = tmp_path_factory.getbasetemp() / f"mutated_{name}"
    path.write_bytes(bytes(content))
    _load_or_format_error(path)
