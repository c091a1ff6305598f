"""Policies loaded from a checkpoint: an exported program (``torch.export.save`` output), so no Python
class is needed to run it.

Contract (what the RL loops export, and what anyone else can export too): ``forward`` takes the
environment's dense observation fields, by name, as tensors with a leading batch dimension of 1
(integer grids as int64, floats as float32) plus ``action_mask`` (bool ``[1, n_actions]``), and
returns logits ``[1, n_actions]``. The policy masks invalid actions and takes the arg-max, or samples
when ``sample=True``. The module's recurrent state, if any, is its own business (keep it inside).

Loading never runs code from the file. ``torch.export.load`` on its own would: it unpickles weights
and constants saved with ``use_pickle`` (``torch.load(weights_only=False)``), retries the sample
inputs with ``weights_only=False`` when the safe load fails, ``exec``s the archive's guard code,
``sympify``s (``eval``s) its shape expressions, imports modules named in its input specs, pastes
attribute names into generated Python source, and loads AOTInductor shared libraries. So the archive
is read into memory once and inspected first (:func:`check_archive`): only the members, operators,
names and expressions that ``torch.export.save`` writes for a plain program pass; everything else is
refused with :class:`UnsafeCheckpointError`, naming the file and the reason. TorchScript files are
refused too (``torch.jit.load`` compiles and runs the code they carry). See ``docs/security.md``.
"""
from __future__ import annotations

import io
import json
import keyword
import logging
import re
from pathlib import Path
from typing import Any

import numpy as np

from .base import LddEnv, Policy

log = logging.getLogger(__name__)

__all__ = ["CheckpointPolicy", "UnsafeCheckpointError", "check_archive", "load_exported"]


class UnsafeCheckpointError(ValueError):
    """A policy file that is refused: loading it could run code from it, or it is not an exported policy."""

    def __init__(self, path, reason: str):
        self.path, self.reason = str(path), reason
        super().__init__(f"{self.path}: {reason}")


# ---- what torch.export.save writes -----------------------------------------------------------------

_MEMBERS = {"archive_format", "archive_version", "byteorder", ".data/version", ".data/serialization_id",
            "models/model.json", "data/weights/model_weights_config.json",
            "data/constants/model_constants_config.json", "data/sample_inputs/model.pt"}
_MEMBER_RE = re.compile(r"data/weights/weight_\d+|data/constants/tensor_\d+|extra/[A-Za-z0-9_.-]+")
_NAME_RE = re.compile(r"[A-Za-z0-9_]*(?:\.[A-Za-z0-9_]+)*")  # no quotes, brackets or operators
_SPECIAL_FLOATS = {"Infinity", "-Infinity", "NaN"}

# symbolic-shape operators the serializer writes as plain Python names
_SYM_TARGETS = {f"_operator.{n}" for n in ("getitem", "add", "sub", "mul", "floordiv", "truediv", "mod",
                                            "pow", "neg", "pos", "eq", "ne", "lt", "le", "gt", "ge", "and_",
                                            "or_", "not_")} \
    | {f"torch.{n}" for n in ("sym_float", "sym_int", "sym_max", "sym_min", "sym_not", "sym_ite", "sym_sqrt",
                              "sym_sum")} \
    | {f"math.{n}" for n in ("trunc", "ceil", "floor", "sqrt")}
# higher-order operators that only run subgraphs of the same (checked) program
_HOPS = {"cond", "while_loop", "map_impl", "scan", "wrap_with_set_grad_enabled", "wrap_with_autocast",
         "invoke_subgraph"}
_OP_RE = re.compile(r"torch\.ops\.(aten|prims)\.(\w+)\.(\w+)")
_FILE_ARGS = {"filename", "file", "path", "f"}  # aten::from_file, aten::save: files, not tensors

# shape expressions (sympified by torch): numbers, symbols s0/u3/..., operators, these functions
_SYMPY_NAMES = {"FloorDiv", "ModularIndexing", "Where", "PythonMod", "Mod", "CleanDiv", "CeilToInt",
                "FloorToInt", "CeilDiv", "LShift", "RShift", "PowByNatural", "FloatPow", "FloatTrueDiv",
                "IntTrueDiv", "IsNonOverlappingAndDenseIndicator", "TruncToFloat", "TruncToInt", "RoundToInt",
                "RoundDecimal", "ToFloat", "Identity", "Max", "Min", "Abs", "Eq", "Ne", "Lt", "Le", "Gt",
                "Ge", "And", "Or", "Not", "True", "False", "oo"}
_EXPR_TOKEN = re.compile(r"\s*(?:(\d+(?:\.\d+)?(?:e[+-]?\d+)?)"  # a number
                         r"|([A-Za-z_]\w*)"  # a name
                         r"|(\*\*|//|==|!=|<=|>=|[-+*/%(),<>]))")  # an operator
_SYMBOL_RE = re.compile(r"[a-z]{1,4}\d+")

_SPEC_TYPES = {None, "builtins.tuple", "builtins.list", "builtins.dict", "collections.OrderedDict"}
_GRAPH_INPUTS = {"as_tensor", "as_int", "as_float", "as_bool", "as_none", "as_sym_int", "as_sym_float",
                 "as_sym_bool"}


class _Refused(Exception):
    pass


def _name(s: Any, what: str) -> None:
    if not isinstance(s, str) or not _NAME_RE.fullmatch(s) or any(a.startswith("__") for a in s.split(".")):
        raise _Refused(f"{what} {str(s)[:80]!r} is not a plain dotted name")


def _target(t: Any) -> None:
    if t in _SYM_TARGETS:
        return
    if isinstance(t, str):
        m = _OP_RE.fullmatch(t)
        if m:
            import torch
            try:
                op = getattr(getattr(getattr(torch.ops, m[1]), m[2]), m[3])
            except (AttributeError, RuntimeError):
                op = None
            if isinstance(op, torch._ops.OpOverload):
                if not any(a.name in _FILE_ARGS for a in op._schema.arguments):
                    return
                raise _Refused(f"operator {t!r} reads or writes files")
        hop = t.removeprefix("torch.ops.higher_order.")
        if hop != t and hop in _HOPS:
            return
    raise _Refused(f"operator {str(t)[:80]!r} is not an allowed operator (ATen/prims ops and a few "
                   "control-flow operators only)")


def _expr(s: Any) -> None:
    if not isinstance(s, str) or len(s) > 10_000:
        raise _Refused("shape expression is not a short string")
    pos = 0
    while pos < len(s.rstrip()):
        m = _EXPR_TOKEN.match(s, pos)
        if not m or m.end() == pos:
            raise _Refused(f"shape expression {s[:80]!r} has an unexpected character at {pos}")
        name = m[2]
        if name is not None and name not in _SYMPY_NAMES and not _SYMBOL_RE.fullmatch(name):
            raise _Refused(f"shape expression {s[:80]!r} names {name!r}")
        pos = m.end()


def _spec(s: Any, what: str) -> None:
    """A pytree spec (JSON in a string): only builtin containers, and no enum keys (torch imports those)."""
    try:
        _protocol, tree = json.loads(s)
    except (TypeError, ValueError) as e:
        raise _Refused(f"{what} is not a pytree spec ({e})") from None

    def walk(node):
        if not isinstance(node, dict) or set(node) != {"type", "context", "children_spec"}:
            raise _Refused(f"{what} is not a pytree spec")
        if node["type"] not in _SPEC_TYPES:
            raise _Refused(f"{what} holds a {str(node['type'])[:80]!r} (builtin containers only)")
        if node["context"] is not None and "__enum__" in node["context"]:
            raise _Refused(f"{what} names an enum class (torch would import its module)")
        for c in node["children_spec"]:
            walk(c)
    walk(tree)


def _model(obj: Any, key: str = "") -> None:
    """Every string in the program's JSON is a plain name, except those torch only stores or quotes."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            if k in ("target", "as_operator"):
                _target(v)
            elif k == "expr_str":
                _expr(v)
            elif k in ("in_spec", "out_spec"):
                if v is not None:
                    _spec(v, k)
            elif k == "guards_code":
                if v:
                    raise _Refused("the program carries guard code (torch exec()s it)")
            elif k in ("custom_obj_values", "treespec_namedtuple_fields", "custom_obj", "as_custom_obj"):
                if v:
                    raise _Refused(f"the program holds {k} (pickled objects or generated classes)")
            elif k == "forward_arg_names":
                if not isinstance(v, list) or not all(isinstance(a, str) and a.isidentifier()
                                                      and not keyword.iskeyword(a) for a in v):
                    raise _Refused("forward_arg_names are not Python identifiers")
            elif k == "metadata" or k == "torch_version":
                pass  # stack traces and module paths, stored as text and never run
            elif k in ("as_string", "as_strings"):
                if key == "graph_inputs":
                    raise _Refused("a string program input (torch pastes it into guard code)")
            elif k == "inputs" and key == "graph" and isinstance(v, list):
                for a in v:
                    if not isinstance(a, dict) or not set(a) <= _GRAPH_INPUTS:
                        raise _Refused(f"program input {str(a)[:80]} is not a tensor or a number")
                _model(v, "graph_inputs")
            else:
                _name(k, "key")
                _model(v, k)
    elif isinstance(obj, list):
        for v in obj:
            _model(v, key)
    elif isinstance(obj, str):
        if obj not in _SPECIAL_FLOATS:
            _name(obj, f"{key or 'value'}")


def _payload_config(reader, member: str, names: set[str], prefix: str, pattern: str) -> None:
    if member not in names:
        raise _Refused(f"{member} is missing")
    try:
        cfg = json.loads(reader.get_record(member))
        entries = cfg["config"].items()
    except (ValueError, KeyError, TypeError, AttributeError) as e:
        raise _Refused(f"{member} is not a payload config ({type(e).__name__}: {e})") from None
    for fqn, meta in entries:
        _name(fqn, f"{member}: entry")
        if not isinstance(meta, dict) or meta.get("use_pickle") is not False:
            raise _Refused(f"{member}: {fqn!r} is stored as a pickle (torch.load(weights_only=False) would "
                           "run it); only raw tensor bytes are accepted")
        path = meta.get("path_name")
        if not isinstance(path, str) or not re.fullmatch(pattern, path) or prefix + path not in names:
            raise _Refused(f"{member}: {fqn!r} points at {str(path)[:80]!r}, not a raw tensor member")
        if not isinstance(meta.get("tensor_meta"), dict):
            raise _Refused(f"{member}: {fqn!r} has no tensor metadata")


def check_archive(path: str | Path, data: bytes) -> None:
    """Refuse (UnsafeCheckpointError) unless ``data``, the bytes of ``path``, is a plain exported program
    that ``torch.export.load`` reads without unpickling, exec-ing, eval-ing or importing anything."""
    import torch
    try:
        reader = torch._C.PyTorchFileReader(io.BytesIO(data))  # the reader torch.export.load uses
        names = set(reader.get_all_records())
    except (RuntimeError, ValueError) as e:
        raise UnsafeCheckpointError(path, f"not an exported policy (not a torch archive: {str(e)[:120]})") \
            from None
    if "data.pkl" in names or "constants.pkl" in names or any(n.startswith("code/") for n in names):
        raise UnsafeCheckpointError(path, "refused: a TorchScript file (torch.jit.load would compile and run "
                                          "the code it carries); export the policy with torch.export.save")
    if "models/model.json" not in names or "archive_format" not in names:
        raise UnsafeCheckpointError(path, "not an exported policy (no models/model.json: not a "
                                          "torch.export.save archive)")
    try:
        if reader.get_record("archive_format") != b"pt2":
            raise _Refused("archive_format is not pt2")
        for n in sorted(names):
            if n in _MEMBERS or _MEMBER_RE.fullmatch(n):
                continue
            why = ("compiled AOTInductor code" if n.startswith("data/aotinductor/") else
                   "a pickled object" if "obj_" in n or n.endswith((".pt", ".pkl")) else "an unknown member")
            raise _Refused(f"member {n[:120]!r} is {why}")
        _payload_config(reader, "data/weights/model_weights_config.json", names, "data/weights/",
                        r"weight_\d+")
        _payload_config(reader, "data/constants/model_constants_config.json", names, "data/constants/",
                        r"tensor_\d+")
        if "data/sample_inputs/model.pt" in names:
            # torch retries these with weights_only=False when the safe load fails: make sure it cannot fail
            try:
                torch.load(io.BytesIO(reader.get_record("data/sample_inputs/model.pt")), weights_only=True)
            except Exception as e:
                raise _Refused("data/sample_inputs/model.pt is not plain tensors: the safe unpickler "
                               f"rejects it ({type(e).__name__}), and torch would retry it unrestricted") \
                    from None
        try:
            program = json.loads(reader.get_record("models/model.json"))
        except ValueError as e:
            raise _Refused(f"models/model.json is not JSON ({e})") from None
        if not isinstance(program, dict) or not isinstance(program.get("graph_module"), dict):
            raise _Refused("models/model.json is not an exported program")
        _model(program)
    except _Refused as e:
        raise UnsafeCheckpointError(path, f"refused: {e}") from None


def load_exported(path: str | Path):
    """The ``torch.nn.Module`` of the exported program in ``path``, after :func:`check_archive`.

    The file is read once; the bytes that were checked are the bytes torch loads."""
    import torch
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise UnsafeCheckpointError(path, f"cannot read the policy: {e.strerror or e}") from None
    check_archive(path, data)
    try:
        return torch.export.load(io.BytesIO(data)).module()
    except Exception as e:  # a well-formed but broken program
        raise UnsafeCheckpointError(path, f"not an exported policy ({type(e).__name__}: {str(e)[:200]})") \
            from None


class CheckpointPolicy(Policy):
    def __init__(self, path: str | Path, seed: int | None = None, sample: bool = False):
        import torch
        self.path = Path(path)
        if not self.path.is_file():
            raise ValueError(f"policy {path!r}: no such checkpoint file (expected torch.export.save output)")
        self.module = load_exported(self.path)
        self.sidecar = _sidecar(self.path)
        self._start = True
        self.name = f"checkpoint:{self.path.name}"
        self.sample = sample
        self.rng = np.random.default_rng(seed)
        self._torch = torch

    def reset(self, env: LddEnv, seed: int | None = None) -> None:
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self._names = [f.name for f in env.fields if f.dense]
        if self.sidecar is not None:  # the program's own inputs (text and episode_start come separately)
            extra = set(self.sidecar["text"]) | {"episode_start"}
            self._names = [n for n in self.sidecar["inputs"] if n not in extra]
        self._start = True

    def act(self, obs: dict[str, Any], env: LddEnv) -> int:
        torch = self._torch
        inputs = {}
        for n in self._names:
            a = np.asarray(obs[n])
            t = torch.from_numpy(a.astype(np.float32 if a.dtype.kind == "f" else np.int64))
            inputs[n] = t.unsqueeze(0)
        if self.sidecar is not None:
            for n, spec in self.sidecar["text"].items():
                src = spec.get("field", n)   # rows of a command list read beside it: their field
                text = obs[src] if isinstance(obs.get(src), str) else (env.episode_values() or {}).get(src)
                inputs[n] = torch.from_numpy(_token_ids(text, spec, n, self.path)).unsqueeze(0)
            if self.sidecar.get("episode_start"):
                inputs["episode_start"] = torch.tensor([self._start])
            self._start = False
        mask = torch.from_numpy(np.asarray(obs["action_mask"], bool)).unsqueeze(0)
        with torch.no_grad():
            logits = self.module(inputs, mask)[0].double().numpy()
        logits = np.where(np.asarray(obs["action_mask"], bool), logits, -np.inf)
        if not self.sample:
            return int(np.argmax(logits))
        p = np.exp(logits - logits.max())
        return int(self.rng.choice(len(p), p=p / p.sum()))


# Text cannot enter an exported program, so ldd's RL export writes ``<policy>.json`` beside it: the
# program's input names, each text field's vocabulary (lower-cased \w+ words; 0 padding, 1 unknown)
# and whether the program wants ``episode_start`` (bool [1], True at an episode's first step: it
# clears the recurrent state the program keeps in its buffers). Plain JSON, never code.
def _sidecar(path: Path) -> dict | None:
    side = path.with_name(path.name + ".json")
    if not side.is_file():
        return None
    try:
        d = json.loads(side.read_text())
        if d.get("format") != "ldd-policy" or not isinstance(d.get("inputs"), dict):
            raise ValueError("not an ldd-policy sidecar")
        text = d.get("text") or {}
        if not isinstance(text, dict):
            raise ValueError(f"'text' is a {type(text).__name__}, not an object of text inputs")
    except (ValueError, KeyError, TypeError, AttributeError) as e:
        raise UnsafeCheckpointError(side, f"not a policy sidecar ({type(e).__name__}: {e})") from None
    d["text"] = {}
    for n, v in text.items():
        try:   # each text input's spec on its own, so an error names the input it is about
            spec = {"index": {t: i for i, t in enumerate(v["tokens"])}, "max_len": int(v["max_len"]),
                    "rows": int(v.get("rows", 0)), "field": str(v.get("field", n))}
            if spec["max_len"] < 1 or spec["rows"] < 0:
                raise ValueError(f"max_len {spec['max_len']} and rows {spec['rows']}: max_len must be "
                                 f">= 1, rows >= 0")
        except (ValueError, KeyError, TypeError, AttributeError) as e:
            raise UnsafeCheckpointError(side, f"text input {str(n)[:60]!r}: not a usable spec "
                                        f"({type(e).__name__}: {e})") from None
        d["text"][n] = spec
    return d


def _token_ids(text: str | None, spec: dict, name: str = "", path: Path | None = None) -> np.ndarray:
    """Ids of text input ``name`` (of the policy ``path``, for errors) as its sidecar ``spec`` says."""
    if spec.get("rows"):   # a command list (a JSON array): [rows, max_len], one command a row
        try:
            commands = json.loads(text or "[]")
            if not isinstance(commands, list):
                raise ValueError(f"a JSON {type(commands).__name__}")
        except (ValueError, TypeError) as e:
            where = f"policy {path}: " if path is not None else ""
            field = spec.get("field", name)
            raise ValueError(f"{where}text input {name!r} wants observation field {field!r} as a JSON list "
                             f"of commands; it is not one ({e}): {str(text)[:80]!r}") from None
        out = np.zeros((spec["rows"], spec["max_len"]), np.int64)
        for k, c in enumerate(commands[:spec["rows"]]):
            out[k] = _token_ids(str(c), {**spec, "rows": 0})
        return out
    ids = [spec["index"].get(w, 1) for w in re.findall(r"\w+", text.lower())] if text else []
    out = np.zeros(spec["max_len"], np.int64)
    ids = ids[:spec["max_len"]]
    out[:len(ids)] = ids
    return out
