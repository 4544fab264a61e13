"""PlayCanvas SOG v2 (playcanvas/splat-transform, SuperSplat): a ``meta.json`` plus lossless WebP images.

Forms: a bundled ``.sog`` (a ZIP with every file at its root, STORED, ``meta.json`` last, no archive
comment) or an unbundled folder (``meta.json`` with the WebP files it names beside it; ``load_scene``
takes the ``meta.json`` path or the folder; ``save_scene`` to a path named ``meta.json``, or to any
``.json`` path with ``format="sog"``, writes this form).

Every per-Gaussian image is W x H RGBA; Gaussian i sits at texel (i mod W, i div W), and the scene keeps
this texel (file) order. Texels past ``count`` are padding and ignored.

- ``means_l`` / ``means_u``: per axis t = sign(v) ln(1 + |v|), q = 65535 (t - min) / (max - min) as 16
  bits (low byte in means_l, high in means_u; RGB = xyz). ``means.mins/maxs`` are in the t domain.
- ``quats``: smallest three. The w-first unit quaternion times +-sqrt 2 (sign making the largest
  component k positive); the other three, in index order, as 255 (c / 2 + 0.5) in RGB; A = 252 + k.
- ``scales``: RGB index ``scales.codebook`` (256 log scales shared by the three axes).
- ``sh0``: RGB index ``sh0.codebook`` (256 DC coefficients shared by the channels); A = opacity x 255
  (linear, after the sigmoid).
- ``shN`` (SH degree > 0): ``shN_labels`` holds a 16-bit palette index per Gaussian (R low, G high);
  ``shN_centroids`` is 64 C wide for C = 3, 8, 15 coefficients per channel, palette entry e's
  coefficient j at pixel ((e mod 64) C + j, e div 64), RGB = ``shN.codebook`` indices of channels 0-2.

Reading: only ``version: 2`` (legacy v1 without ``version``, and v3, are refused by name). The band
count comes from the centroids' width and must agree with ``shN.bands``; a label at or past the palette
size gives zero SH (as splat-transform does); a quaternion tag outside 252-255 gives the identity (also
as splat-transform), with a ``SceneWarning``. A null ``codebook[0]`` (older writers) is patched as the
PlayCanvas engine does: ``cb[1] + (cb[1] - cb[255]) / 255``.

Writing keeps the scene's order (no Morton sort: readers do not depend on order, and the file's texel
order then equals the scene's). Image size W = 4 ceil(sqrt(N) / 4), H = 4 ceil(N / W / 4), as
splat-transform. All quantisation rounds to the nearest level:

- codebooks (scales, sh0, shN): the distinct values themselves when there are at most 256 (so a SOG
  read and written again keeps its codebooks exactly), else 1-D k-means (Lloyd iterations from
  quantiles) over the pooled finite values (a fixed-seed sample of at most 4M), float32, ascending;
  each value is labelled with its nearest entry.
- shN palette: the Gaussians' codebook-quantised SH vectors. When there are at most 65536 distinct ones
  the palette is exact (no loss beyond the codebook); otherwise a variance-splitting tree (repeatedly
  split the cluster of largest squared error at its mean along its widest coefficient) makes 65536
  clusters whose means, re-quantised through the codebook, form the palette. ``shN.count`` is the
  palette's size.
- opacity: round(sigmoid(logit) x 255); read back as a float64 logit of A / 255 clipped to
  [1e-6, 1 - 1e-6].

Quantisation: positions 1/65535 of each axis's range in the log domain; rotation components ~1/180;
opacity 1/255; scales, colours and SH to their nearest codebook entry.
"""

from __future__ import annotations

import io
import json
import math
import struct
import warnings
import zipfile
from pathlib import Path, PurePosixPath
from typing import BinaryIO

import numpy as np

from ...errors import SceneFormatError
from ...fileio import atomic_write, atomic_write_bytes
from ..model import GaussianScene
from ._common import SceneWarning, check_count, fail, finish_scene, prob_to_logit, require_finite, sigmoid, unit_quats

NAME = "sog"
EXTENSIONS = (".sog", "meta.json")  # a path ending meta.json is the unbundled folder form
MAX_SH_DEGREE = 3
KEEPS_EXTRAS = False

_ZIP_MAGIC = b"PK\x03\x04"
_META = "meta.json"
_MAX_META_BYTES = 16 << 20
_MAX_ENTRY_BYTES = 1 << 30
_MAX_SIDE = 16383  # WebP's limit per side
_CODEBOOK = 256
_PALETTE = 65536
_SAMPLE = 4_000_000  # values a codebook is fitted on, at most
_SQRT2 = math.sqrt(2.0)
_BANDS = {3: 1, 8: 2, 15: 3}  # coefficients per channel -> SH bands
_FILES = {  # meta key -> the files it names, in order
    "means": ("means_l.webp", "means_u.webp"),
    "scales": ("scales.webp",),
    "quats": ("quats.webp",),
    "sh0": ("sh0.webp",),
    "shN": ("shN_centroids.webp", "shN_labels.webp"),
}


# -- detection ------------------------------------------------------------------------------------------


def sniff(head: bytes, size: int) -> bool:
    """A ZIP whose first entry is a WebP image or ``meta.json`` (``meta.json`` comes last in real files,
    so it is usually past the sniffed bytes), or a JSON object with ``means`` and ``quats`` keys."""
    if head[:4] == _ZIP_MAGIC and len(head) >= 30:
        name_len = struct.unpack_from("<H", head, 26)[0]
        name = head[30 : 30 + name_len].lower()
        return name.endswith(b".webp") or name == b"meta.json" or b"meta.json" in head
    text = head.lstrip()
    return text[:1] == b"{" and b'"means"' in text and b'"quats"' in text


def is_unbundled_target(path: str | Path) -> bool:
    """Whether ``save_scene`` should write the unbundled form to ``path`` (a ``.json`` name)."""
    return Path(path).name.lower().endswith(".json")


# -- reading ---------------------------------------------------------------------------------------------


class _Source:
    """The files of one SOG: entries of a ZIP, or files beside a ``meta.json``."""

    def __init__(self, path: Path):
        self.path = path
        self.zip: zipfile.ZipFile | None = None
        with open(path, "rb") as f:
            magic = f.read(4)
        if magic != _ZIP_MAGIC and path.name.lower().endswith(".sog"):
            raise fail(path, "sog: not a ZIP bundle (no PK signature at the start)")
        if magic == _ZIP_MAGIC:
            try:
                self.zip = zipfile.ZipFile(path)
            except Exception as e:  # zipfile signals a bad archive with BadZipFile, OSError, ValueError...
                raise fail(path, f"sog: not a readable ZIP bundle ({e})") from None

    def close(self) -> None:
        if self.zip is not None:
            self.zip.close()

    def meta_bytes(self) -> bytes:
        if self.zip is None:
            if self.path.stat().st_size > _MAX_META_BYTES:
                raise fail(self.path, f"sog: meta.json is larger than {_MAX_META_BYTES} bytes")
            return self.path.read_bytes()
        return self._entry(_META, "the bundle has no meta.json entry", _MAX_META_BYTES)

    def file(self, name: str, field: str) -> bytes:
        """The bytes of texture ``name``, listed in meta.json at ``field``."""
        if self.zip is not None:
            return self._entry(name, f"meta.json {field} names {name!r}, which the bundle lacks", _MAX_ENTRY_BYTES)
        rel = PurePosixPath(name)
        if rel.is_absolute() or ".." in rel.parts or "\\" in name or not rel.parts:
            raise fail(self.path, f"sog: meta.json {field} names {name!r}, not a path inside the folder")
        target = self.path.parent.joinpath(*rel.parts)
        if not target.is_file():
            raise fail(self.path, f"sog: meta.json {field} names {name!r}, but {target} does not exist")
        if target.stat().st_size > _MAX_ENTRY_BYTES:
            raise fail(self.path, f"sog: {target} is larger than {_MAX_ENTRY_BYTES} bytes")
        return target.read_bytes()

    def _entry(self, name: str, missing: str, limit: int) -> bytes:
        try:
            info = self.zip.getinfo(name)
        except KeyError:
            raise fail(self.path, f"sog: {missing}") from None
        if info.file_size > limit:
            raise fail(self.path, f"sog: bundle entry {name!r} declares {info.file_size} bytes (limit {limit})")
        try:
            return self.zip.read(info)
        except Exception as e:  # BadZipFile, NotImplementedError, zlib/lzma/bz2 errors, bad CRC...
            raise fail(self.path, f"sog: cannot read bundle entry {name!r} ({e})") from None


def read(path: str | Path) -> GaussianScene:
    path = Path(path)
    src = _Source(path)
    try:
        return _read(path, src)
    finally:
        src.close()


def _read(path: Path, src: _Source) -> GaussianScene:
    try:
        meta = json.loads(src.meta_bytes().decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as e:
        raise fail(path, f"sog: meta.json is not valid JSON ({e})") from None
    if not isinstance(meta, dict):
        raise fail(path, "sog: meta.json is not a JSON object")
    version = meta.get("version")
    if version is None:
        raise fail(path, "sog: meta.json has no 'version' (legacy SOG v1); only SOG v2 is supported")
    if version != 2 or isinstance(version, bool):
        raise fail(path, f"sog: meta.json 'version' is {version!r}; only SOG version 2 is supported")
    n = _integer(path, meta, "count")
    check_count(path, n)
    if n == 0:
        raise fail(path, "sog: the scene holds no Gaussians (count 0)")
    for key in ("means", "scales", "quats", "sh0"):
        if not isinstance(meta.get(key), dict):
            raise fail(path, f"sog: meta.json lacks the '{key}' object")
    mins = _numbers(path, meta["means"], "means.mins", 3)
    maxs = _numbers(path, meta["means"], "means.maxs", 3)
    scale_cb = _codebook(path, meta["scales"], "scales")
    sh0_cb = _codebook(path, meta["sh0"], "sh0")

    means_l = _image(path, src, meta, "means", 0)
    w, h = means_l.shape[1], means_l.shape[0]
    if n > w * h:
        raise fail(path, f"sog: count {n} exceeds the {w}x{h} = {w * h} texels of means_l")

    def texels(key: str, i: int = 0) -> np.ndarray:
        img = means_l if (key, i) == ("means", 0) else _image(path, src, meta, key, i, (w, h))
        return img.reshape(-1, 4)[:n]

    ml, mu = texels("means"), texels("means", 1)
    q16 = (mu[:, :3].astype(np.float64) * 256.0 + ml[:, :3]) / 65535.0
    with np.errstate(over="ignore", invalid="ignore"):
        t = mins + (maxs - mins) * q16
        means = (np.sign(t) * np.expm1(np.abs(t))).astype(np.float32)  # overflow -> inf, dropped later

    quats = unpack_quats(path, texels("quats"))
    log_scales = scale_cb[texels("scales")[:, :3]]
    sh0 = texels("sh0")
    opacity_logits = prob_to_logit(sh0[:, 3].astype(np.float64) / 255.0)

    sh_n = meta.get("shN")
    if sh_n is None:
        sh = sh0_cb[sh0[:, :3]][:, None, :]
    else:
        rest = _read_sh_n(path, src, meta, sh_n, texels("shN", 1))
        sh = np.concatenate([sh0_cb[sh0[:, :3]][:, None, :], rest], axis=1)
    return finish_scene(path, NAME, means, quats, log_scales, opacity_logits, sh)


def _read_sh_n(path: Path, src: _Source, meta: dict, sh_n, labels_rgba: np.ndarray) -> np.ndarray:
    if not isinstance(sh_n, dict):
        raise fail(path, "sog: meta.json 'shN' is not an object")
    cb = _codebook(path, sh_n, "shN")
    cent = _image(path, src, meta, "shN", 0)
    ch, cw = cent.shape[:2]
    c = cw // 64
    if cw % 64 or c not in _BANDS:
        raise fail(path, f"sog: shN_centroids is {cw} wide, not 64 x 3, 8 or 15 (SH bands 1-3)")
    bands = sh_n.get("bands")
    if bands is not None and bands != _BANDS[c]:
        raise fail(path, f"sog: meta.json shN.bands is {bands!r} but shN_centroids' width {cw} means {_BANDS[c]} bands")
    entries = 64 * ch
    if "count" in sh_n:
        entries = min(entries, _integer(path, sh_n, "count", "shN.count"))
    palette = cb[cent[..., :3].reshape(ch * 64, c, 3)]  # [entry, coefficient, channel]
    labels = labels_rgba[:, 0].astype(np.int64) | (labels_rgba[:, 1].astype(np.int64) << 8)
    valid = labels < entries
    rest = palette[np.where(valid, labels, 0)]
    rest[~valid] = 0.0
    return rest


def _image(path: Path, src: _Source, meta: dict, key: str, i: int, size: tuple[int, int] | None = None) -> np.ndarray:
    """``[H, W, 4]`` uint8 RGBA of ``meta[key].files[i]``; ``size`` (W, H) is checked before decoding."""
    from PIL import Image

    field = f"{key}.files[{i}]"
    files = meta[key].get("files") if isinstance(meta[key], dict) else None
    if not isinstance(files, list) or len(files) <= i or not isinstance(files[i], str):
        want = len(_FILES[key])
        raise fail(path, f"sog: meta.json {key}.files must list {want} file name{'s' if want > 1 else ''}")
    data = src.file(files[i], field)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            img = Image.open(io.BytesIO(data), formats=["WEBP"])
            if size is not None and img.size != size:
                raise fail(path, f"sog: {files[i]} ({field}) is {img.size[0]}x{img.size[1]}, expected {size[0]}x{size[1]} like means_l")
            if max(img.size) > _MAX_SIDE:
                raise fail(path, f"sog: {files[i]} is {img.size[0]}x{img.size[1]}, beyond WebP's {_MAX_SIDE} per side")
            rgba = np.asarray(img.convert("RGBA"))
    except SceneFormatError:
        raise
    except Exception as e:  # Pillow signals bad data with OSError, ValueError, SyntaxError, DecompressionBombError...
        raise fail(path, f"sog: {files[i]} ({field}) is not a readable WebP image ({e})") from None
    return rgba


def unpack_quats(path: Path, rgba: np.ndarray) -> np.ndarray:
    """``[N, 4]`` RGBA texels -> ``[N, 4]`` float32 w-first quaternions; ``path`` names the file in the
    warning about tags outside 252-255."""
    abc = (rgba[:, :3].astype(np.float64) / 255.0 * 2.0 - 1.0) / _SQRT2
    tag = rgba[:, 3].astype(np.int64) - 252
    bad = (tag < 0) | (tag > 3)
    k = np.where(bad, 0, tag)
    dropped = np.sqrt(np.maximum(0.0, 1.0 - np.sum(abc * abc, axis=1)))
    q = np.empty((len(rgba), 4), dtype=np.float64)
    others = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]])[k]
    np.put_along_axis(q, others, abc, axis=1)
    np.put_along_axis(q, k[:, None], dropped[:, None], axis=1)
    if bad.any():
        warnings.warn(
            f"{path}: {int(bad.sum())} quaternion tags outside 252-255 read as the identity rotation",
            SceneWarning,
            stacklevel=5,  # the caller of load_scene
        )
        q[bad] = [1.0, 0.0, 0.0, 0.0]
    return q.astype(np.float32)


def _integer(path: Path, obj: dict, key: str, field: str | None = None) -> int:
    v = obj.get(key)
    if not _is_number(v) or v != int(v):
        raise fail(path, f"sog: meta.json {field or key!r} must be an integer, got {v!r}")
    return int(v)


def _numbers(path: Path, obj: dict, field: str, length: int) -> np.ndarray:
    v = obj.get(field.split(".")[-1])
    if not isinstance(v, list) or len(v) != length or not all(_is_number(x) for x in v):
        raise fail(path, f"sog: meta.json {field} must be a list of {length} finite numbers")
    return np.array(v, dtype=np.float64)


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _codebook(path: Path, obj: dict, key: str) -> np.ndarray:
    """``[256]`` float32 codebook of ``obj`` (meta.json's ``key``), with a null first entry patched."""
    cb = obj.get("codebook")
    if not isinstance(cb, list) or len(cb) != _CODEBOOK:
        got = f"{len(cb)} entries" if isinstance(cb, list) else repr(type(cb).__name__)
        raise fail(path, f"sog: meta.json {key}.codebook must hold exactly {_CODEBOOK} numbers, got {got}")
    cb = list(cb)
    if cb[0] is None and _is_number(cb[1]) and _is_number(cb[255]):
        cb[0] = cb[1] + (cb[1] - cb[255]) / 255.0  # PlayCanvas engine's _patchCodebooks
    bad = [i for i, x in enumerate(cb) if not _is_number(x)]
    if bad:
        raise fail(path, f"sog: meta.json {key}.codebook[{bad[0]}] is {cb[bad[0]]!r}, not a finite number")
    return np.array(cb, dtype=np.float32)


# -- writing ---------------------------------------------------------------------------------------------


def write(scene: GaussianScene, f: BinaryIO) -> None:
    """The bundled form: a STORED ZIP, textures in splat-transform's order, ``meta.json`` last."""
    files, meta = _encode(scene)
    with zipfile.ZipFile(f, "w", zipfile.ZIP_STORED) as z:
        for name, data in [*files.items(), (_META, meta)]:
            info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))  # STORED, no extras
            info.external_attr = 0o644 << 16
            z.writestr(info, data)


def write_unbundled(scene: GaussianScene, meta_path: str | Path) -> None:
    """The unbundled form: the WebP files beside ``meta_path``, each written atomically, meta.json last."""
    meta_path = Path(meta_path)
    files, meta = _encode(scene)
    for name, data in files.items():
        atomic_write_bytes(meta_path.parent / name, data)
    atomic_write(meta_path, lambda f: f.write(meta))


def _encode(scene: GaussianScene) -> tuple[dict[str, bytes], bytes]:
    """``({file name: WebP bytes}, meta.json bytes)``."""
    require_finite(scene, NAME)
    n = scene.n
    w = 4 * math.ceil(math.sqrt(n) / 4)
    h = 4 * math.ceil(n / w / 4)
    if max(w, h) > _MAX_SIDE:
        raise SceneFormatError(f"sog: {n} Gaussians need {w}x{h} images, beyond WebP's {_MAX_SIDE} per side")

    def image(rgb: np.ndarray, alpha: np.ndarray | int = 255) -> bytes:
        rgba = np.zeros((w * h, 4), dtype=np.uint8)  # padding stays 0,0,0,0
        rgba[:n, :3] = rgb
        rgba[:n, 3] = alpha
        return _webp(rgba.reshape(h, w, 4))

    files: dict[str, bytes] = {}
    means = scene.means.astype(np.float64)
    t = np.sign(means) * np.log1p(np.abs(means))
    lo, hi = t.min(axis=0), t.max(axis=0)
    span = hi - lo
    q = np.where(span > 0, np.round((t - lo) / np.where(span > 0, span, 1.0) * 65535.0), 0.0)
    q = np.clip(q, 0, 65535).astype(np.uint32)
    files["means_l.webp"] = image(q & 0xFF)
    files["means_u.webp"] = image(q >> 8)
    quat_bytes, tags = pack_quats(scene.quats)
    files["quats.webp"] = image(quat_bytes, tags)
    scale_cb, scale_idx = _fit_codebook(scene.log_scales)
    files["scales.webp"] = image(scale_idx)
    sh0_cb, sh0_idx = _fit_codebook(scene.sh[:, 0])
    alpha = np.clip(np.round(sigmoid(scene.opacity_logits) * 255.0), 0, 255).astype(np.uint8)
    files["sh0.webp"] = image(sh0_idx, alpha)

    meta: dict = {
        "version": 2,
        "asset": {"generator": "sago"},
        "count": n,
        "means": {"mins": lo.tolist(), "maxs": hi.tolist(), "files": list(_FILES["means"])},
        "scales": {"codebook": scale_cb, "files": list(_FILES["scales"])},
        "quats": {"files": list(_FILES["quats"])},
        "sh0": {"codebook": sh0_cb, "files": list(_FILES["sh0"])},
    }
    c = scene.sh.shape[1] - 1
    if c:
        sh_cb, idx = _fit_codebook(scene.sh[:, 1:])  # [N, C, 3] codebook indices
        palette, labels = _sh_palette(idx, np.array(sh_cb, dtype=np.float32))
        rows = -(-len(palette) // 64)
        cent = np.zeros((rows * 64, c, 4), dtype=np.uint8)
        cent[: len(palette), :, :3] = palette
        cent[..., 3] = 255
        files["shN_centroids.webp"] = _webp(cent.reshape(rows, 64 * c, 4))
        lab = np.stack([labels & 0xFF, labels >> 8, np.zeros_like(labels)], axis=1)
        files["shN_labels.webp"] = image(lab)
        meta["shN"] = {"count": len(palette), "bands": _BANDS[c], "codebook": sh_cb, "files": list(_FILES["shN"])}
    return files, json.dumps(meta, separators=(",", ":")).encode()


def _webp(rgba: np.ndarray) -> bytes:
    """Lossless WebP that keeps RGB under alpha 0 (``exact``)."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(rgba), "RGBA").save(buf, "WEBP", lossless=True, exact=True, quality=50, method=2)
    return buf.getvalue()


def pack_quats(quats: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``([N, 3] uint8 smallest three, [N] uint8 tag 252 + k)`` of w-first quaternions."""
    q = unit_quats(quats)
    k = np.argmax(np.abs(q), axis=1)  # the first index wins a tie
    sign = np.where(np.take_along_axis(q, k[:, None], axis=1) < 0, -_SQRT2, _SQRT2)
    others = np.take_along_axis(q * sign, np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]])[k], axis=1)
    b = np.clip(np.round(255.0 * (others * 0.5 + 0.5)), 0, 255).astype(np.uint8)
    return b, (252 + k).astype(np.uint8)


def _fit_codebook(values: np.ndarray) -> tuple[list[float], np.ndarray]:
    """``(256 ascending float32 entries as floats, uint8 nearest-entry index per value)``."""
    v = np.asarray(values, dtype=np.float64)
    flat = v.ravel()
    if flat.size > _SAMPLE:
        flat = flat[np.random.default_rng(0).integers(0, flat.size, _SAMPLE)]
    s = np.sort(flat)
    distinct = s[np.concatenate([[True], s[1:] != s[:-1]])]
    if len(distinct) <= _CODEBOOK and flat.size < v.size:
        distinct = np.unique(v)  # the sample had few values: does the whole set?
    if len(distinct) <= _CODEBOOK:  # exact: the values themselves, the last repeated to fill 256
        cb = np.concatenate([distinct, np.full(_CODEBOOK - len(distinct), distinct[-1])])
    else:
        cb = _lloyd_1d(s)
    cb = np.sort(cb.astype(np.float32)).astype(np.float64)
    edges = (cb[1:] + cb[:-1]) * 0.5
    idx = np.searchsorted(edges, v, side="left").astype(np.uint8)  # the nearest entry
    return cb.tolist(), idx


def _lloyd_1d(s: np.ndarray, iters: int = 30) -> np.ndarray:
    """256 centres of sorted values ``s`` by Lloyd's algorithm, started from quantiles."""
    m = len(s)
    c = s[np.minimum(((np.arange(_CODEBOOK) + 0.5) / _CODEBOOK * m).astype(np.int64), m - 1)].copy()
    csum = np.concatenate([[0.0], np.cumsum(s)])
    for _ in range(iters):
        bounds = np.concatenate([[0], np.searchsorted(s, (c[1:] + c[:-1]) * 0.5), [m]])
        counts = np.diff(bounds)
        sums = csum[bounds[1:]] - csum[bounds[:-1]]
        new = np.where(counts > 0, sums / np.maximum(counts, 1), c)
        new.sort()
        if np.allclose(new, c, rtol=0, atol=1e-12):
            break
        c = new
    return c


def _sh_palette(idx: np.ndarray, cb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``([P, C, 3] uint8 palette, [N] int64 labels)`` for codebook indices ``idx`` ``[N, C, 3]``."""
    n, c = idx.shape[:2]
    flat = np.ascontiguousarray(idx.reshape(n, 3 * c))
    keys = flat.view(np.dtype((np.void, 3 * c))).ravel()
    _, first, labels = np.unique(keys, return_index=True, return_inverse=True)
    labels = labels.reshape(-1)
    if len(first) <= _PALETTE:
        return idx[first], labels.astype(np.int64)
    values = cb[flat]  # [N, 3C] the decoded coefficients
    labels, centres = _split_clusters(values, _PALETTE)
    edges = (cb[1:].astype(np.float64) + cb[:-1]) * 0.5
    palette = np.searchsorted(edges, centres).astype(np.uint8).reshape(-1, c, 3)
    return palette, labels


def _split_clusters(x: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """``([N] labels, [M, D] centres)``, M <= k: start with one cluster and split, level by level, every
    cluster (the ones of largest squared error when the budget runs short) at its mean along its
    coefficient of largest variance."""
    n, d = x.shape
    labels = np.zeros(n, dtype=np.int64)
    m = 1
    rows = np.arange(n)
    while m < k:
        counts = np.bincount(labels, minlength=m).astype(np.float64)
        mean = np.stack([np.bincount(labels, weights=x[:, j], minlength=m) for j in range(d)], axis=1) / counts[:, None]
        sq = np.stack([np.bincount(labels, weights=x[:, j].astype(np.float64) ** 2, minlength=m) for j in range(d)], axis=1)
        var = np.maximum(sq / counts[:, None] - mean**2, 0.0)
        widest = np.argmax(var, axis=1)
        sse = var.sum(axis=1) * counts
        split = (counts > 1) & (var[np.arange(m), widest] > 1e-12)
        if not split.any():
            break
        if split.sum() > k - m:
            ranked = np.argsort(-np.where(split, sse, -1.0), kind="stable")
            split = np.zeros(m, dtype=bool)
            split[ranked[: k - m]] = True
        right = split[labels] & (x[rows, widest[labels]] > mean[labels, widest[labels]])
        new = labels * 2 + right
        _, labels = np.unique(new, return_inverse=True)
        labels = labels.reshape(-1)
        m = int(labels.max()) + 1
    counts = np.bincount(labels, minlength=m).astype(np.float64)
    centres = np.stack([np.bincount(labels, weights=x[:, j], minlength=m) for j in range(d)], axis=1) / counts[:, None]
    return labels, centres
