"""Finding model files, opening them with ONNX Runtime and recognising their family.

onnxruntime is imported here, on first use, and nowhere else in sago.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ...errors import ModelError
from .interfaces import (
    FAMILIES,
    SEGMENTER_FAMILIES,
    GraphSig,
    TensorSig,
    closest_role,
    describe_expected,
    family_candidates,
    family_spec,
    match_roles,
)
from .manifest import check_files, read_manifest

TOKENIZER_FILE = "tokenizer.json"


def ort() -> Any:
    """The onnxruntime module, imported on first use."""
    try:
        import onnxruntime
    except ImportError as e:  # pragma: no cover - it is a dependency
        raise ModelError("onnxruntime is not installed: pip install onnxruntime (or onnxruntime-gpu)") from e
    return onnxruntime


def default_providers() -> list[str]:
    """CUDA first when this onnxruntime build and machine have it, then the CPU."""
    available = ort().get_available_providers()
    return [p for p in ("CUDAExecutionProvider", "CPUExecutionProvider") if p in available] or list(available)


@dataclass(eq=False)
class Graph:
    """An opened model file: its path, signature and ONNX Runtime session."""

    path: Path
    sig: GraphSig
    session: Any
    roles: list[tuple[str, str]] = field(default_factory=list)  # (family, role) pairs it fits

    def run(self, feeds: Mapping[str, Any]) -> dict[str, Any]:
        """Runs the graph; returns every output by name."""
        names = [t.name for t in self.sig.outputs]
        try:
            values = self.session.run(names, dict(feeds))
        except Exception as e:  # onnxruntime raises its own exception types
            raise ModelError(f"{self.path.name}: inference failed: {e}") from e
        return dict(zip(names, values))

    def input(self, name: str) -> TensorSig:
        return next(t for t in self.sig.inputs if t.name == name)


def _dtype(ort_type: str) -> str:
    # onnxruntime spells types "tensor(float)".
    return ort_type[len("tensor("):-1] if ort_type.startswith("tensor(") else ort_type


def _dims(shape: Sequence[Any] | None) -> tuple[int | str | None, ...] | None:
    if shape is None:
        return None
    # Symbolic dims come back as strings, unknown ones as None or -1.
    return tuple(d if isinstance(d, str) or d is None else (None if d < 0 else int(d)) for d in shape)


def open_graph(path: str | Path, providers: Sequence[Any] | None = None) -> Graph:
    """Opens one ``.onnx`` file; raises ``ModelError`` naming it if ONNX Runtime cannot."""
    path = Path(path)
    if not path.is_file():
        raise ModelError(f"{path}: model file not found")
    rt = ort()
    opts = rt.SessionOptions()
    opts.log_severity_level = 3  # keep ORT's warnings about unused initialisers off the console
    try:
        session = rt.InferenceSession(str(path), sess_options=opts, providers=list(providers or default_providers()))
    except Exception as e:
        raise ModelError(f"{path.name}: not a readable ONNX model ({str(e).splitlines()[0][:200]})") from e
    sig = GraphSig(
        tuple(TensorSig(i.name, _dims(i.shape), _dtype(i.type)) for i in session.get_inputs()),
        tuple(TensorSig(o.name, _dims(o.shape), _dtype(o.type)) for o in session.get_outputs()),
    )
    graph = Graph(path, sig, session)
    graph.roles = match_roles(sig)
    return graph


def model_files(models: str | Path) -> list[Path]:
    """The ``.onnx`` files of a models folder (and of its ``onnx/`` subfolder, onnx-community's layout)."""
    root = Path(models)
    if root.is_file():
        return [root]
    if not root.is_dir():
        raise ModelError(f"{root}: models folder not found")
    files = sorted(root.glob("*.onnx")) + sorted((root / "onnx").glob("*.onnx"))
    if not files:
        raise ModelError(f"{root}: no .onnx files found (expected the encoder/decoder exports of SAM2, SAM, "
                         "MobileSAM or EfficientSAM, or the SAM2 video modules)")
    return files


@dataclass(eq=False)
class ModelSet:
    """The graphs of one recognised family, by role."""

    family: str
    graphs: dict[str, Graph]
    folder: Path | None

    @property
    def providers(self) -> list[str]:
        return list(next(iter(self.graphs.values())).session.get_providers())


def open_graphs(models: str | Path | Mapping[str, str | Path], providers: Sequence[Any] | None = None) -> tuple[list[Graph], Path | None]:
    """Opens a folder's model files, one file, or an explicit ``{role: path}`` mapping."""
    if isinstance(models, Mapping):
        return [open_graph(p, providers) for p in models.values()], None
    files = model_files(models)
    return [open_graph(p, providers) for p in files], (Path(models) if Path(models).is_dir() else None)


def _unmatched_report(graphs: list[Graph]) -> str:
    lines = []
    for g in graphs:
        if g.roles:
            lines.append(f"  {g.path.name}: fits " + ", ".join(f"{f} {r}" for f, r in g.roles))
        else:
            fam, role, probs = closest_role(g.sig)
            lines.append(f"  {g.path.name}: fits nothing; closest is {fam} {role}: " + "; ".join(probs[:4]))
            lines.append(g.sig.describe("      "))
    return "\n".join(lines)


def pick_family(graphs: list[Graph], family: str | None, candidates: Sequence[str], source: str) -> ModelSet:
    """Assembles one complete family out of ``graphs`` (the first complete one of ``candidates``)."""
    if family is not None:
        try:
            candidates = family_candidates(family)
        except KeyError:
            known = ", ".join(f.name for f in FAMILIES)
            raise ModelError(f"unknown model family {family!r}; known: {known} (and sam2 for any SAM2 export)") from None
    for name in candidates:
        spec = family_spec(name)
        chosen: dict[str, Graph] = {}
        for role in spec.roles:
            fits = [g for g in graphs if (name, role.role) in g.roles]
            if fits:
                chosen[role.role] = fits[0]
        if len(chosen) == len(spec.roles):
            folder = next(iter(chosen.values())).path.parent
            return ModelSet(name, chosen, folder)
    missing_by_family, partial = [], []
    for name in candidates:
        spec = family_spec(name)
        have = [r.role for r in spec.roles if any((name, r.role) in g.roles for g in graphs)]
        if have:
            need = [r.role for r in spec.roles if r.role not in have]
            missing_by_family.append(f"  {name}: found {', '.join(have)}; missing {', '.join(need)}")
            partial.append(name)
    msg = [f"{source}: no complete {' / '.join(candidates)} model set"]
    if missing_by_family:
        msg.append("partial sets:\n" + "\n".join(missing_by_family))
    msg.append("files:\n" + _unmatched_report(graphs))
    # Spell out the interfaces of the families half found, or of all when none was.
    msg.append("expected (dims in letters are free):\n" + "\n".join(describe_expected(n) for n in (partial or candidates)))
    raise ModelError("\n".join(msg))


# Quantised / half-precision variants that exporters ship beside the plain files (onnx-community's
# onnx/ folder holds a dozen). File names only decide what is opened first, never what a graph is.
_VARIANT = re.compile(r"[._-](fp16|int8|uint8|q4|q4f16|quantized|bnb4)$", re.IGNORECASE)


def load_models(models: str | Path | Mapping[str, str | Path], family: str | None = None,
                providers: Sequence[Any] | None = None, candidates: Sequence[str] = SEGMENTER_FAMILIES) -> ModelSet:
    """Opens the model files and recognises one family among ``candidates``.

    In a folder, variant files (``*_fp16.onnx``, ``*.int8.onnx``, ...) are opened only when the plain
    ones do not make a complete set, to spare loading every variant.
    """
    if isinstance(models, Mapping):
        graphs, _ = open_graphs(models, providers)
        return pick_family(graphs, family, candidates, ", ".join(str(Path(p).name) for p in models.values()))
    files = model_files(models)
    if Path(models).is_dir():
        check_files(Path(models))  # a truncated or missing graph, named before ONNX Runtime's own message
    plain = [f for f in files if not _VARIANT.search(f.stem)]
    graphs = [open_graph(p, providers) for p in plain]
    if len(plain) < len(files):
        try:
            return pick_family(graphs, family, candidates, str(models))
        except ModelError:
            graphs += [open_graph(p, providers) for p in files if p not in plain]
    return pick_family(graphs, family, candidates, str(models))


def describe_models(models_dir: str | Path) -> str:
    """A report for ``sago info --models``: each file, what it fits (or what is off, or why it could not
    be read), and the usable sets."""
    files = model_files(models_dir)
    folder = Path(models_dir) if Path(models_dir).is_dir() else None
    lines = [f"models: {Path(models_dir)}"]
    man = read_manifest(folder) if folder is not None else None
    if man is not None:
        src = f"{man.source.file} (SHA-256 {man.source.sha256})" if man.source else "random weights"
        lines.append(f"manifest: {man.family} {man.model} at {man.resolution} px, from {src}")
    graphs = []
    for path in files:
        try:
            graphs.append(open_graph(path))
        except ModelError as e:
            lines.append(f"{path.relative_to(folder) if folder else path.name}: {str(e).split(': ', 1)[-1]}")
    for g in graphs:
        size_mb = g.path.stat().st_size / 1e6
        fits = ", ".join(f"{f} {r}" for f, r in g.roles) or "no known interface"
        lines.append(f"{g.path.relative_to(folder) if folder else g.path.name} ({size_mb:.1f} MB): {fits}")
        lines.append(g.sig.describe("    "))
        if not g.roles:
            fam, role, probs = closest_role(g.sig)
            lines.append(f"    closest: {fam} {role}: " + "; ".join(probs[:6]))
    usable = []
    for name in (*SEGMENTER_FAMILIES, "grounding-dino"):
        spec = family_spec(name)
        if all(any((name, r.role) in g.roles for g in graphs) for r in spec.roles):
            usable.append(name)
    lines.append("segmenter: " + (", ".join(n for n in usable if n != "grounding-dino") or "none"))
    text = "grounding-dino" in usable
    tok = folder is not None and (folder / TOKENIZER_FILE).is_file()
    lines.append("text prompts: " + ("yes" if text and tok else
                                     "no (" + ("missing " + TOKENIZER_FILE if text else "no Grounding DINO graph") + ")"))
    lines.append("providers: " + (", ".join(graphs[0].session.get_providers()) if graphs else "-"))
    return "\n".join(lines)
