"""A fitted :class:`~dualest.model.Model` as one portable file: HDF5 with a versioned schema and a checksum.

No pickle (loading a pickle runs code): every array is a dataset, every setting a JSON attribute.
The file holds everything the estimators need — the POD basis, both ROMs' operators and residual
covariances, the polytopic nodes and weight function (with its parameter coordinate), the filter
parameters (priors, process and sensor noise), the sensors, the reconstruction lifts, the recipe —
and the provenance (dualest version, date, a checksum of the training data).  It is written
atomically (temporary file, then rename), and a file whose arrays do not match the stored SHA-256
is refused on load.

Layout (schema ``dualest.Model/1``)::

    /                   attrs: format, created, dualest, recipe (JSON), noise_std, sensors (JSON),
                        provenance (JSON), checksum (SHA-256 of every dataset, in name order)
    /robust/            U, A, Q, singular_values
    /polytopic/         operators, params, Q;  attrs: weights (JSON), fit_info (JSON, with selection_notes)
    /filter/robust/     the KFParams leaves;   /filter/adaptive/  the AdaptiveParams leaves
    /filter/p_model_var the model's own error variance in p at each node (optional; older files lack it)
    /filter/bank_Q      the multiple-model bank's process noise (optional; older files lack it: adaptive's Q)
    /lifts/<id>/        B, [E];  attrs: p_lo, p_hi (floats; arrays (d,) for a vector parameter), degree, quadratic,
                        x_scale, notes (JSON list; absent in older files), caps (a vector parameter's largest
                        exponent per component; absent for a scalar one and in older files), shares (an id it
                        equals)
    /layout/            the training data's grid: attrs space (JSON: space_dims, space_shape, coord_dims), coords/
    /identifiability/   the profile likelihood of p (:class:`dualest.identifiability.Identifiability`): its arrays
                        as datasets, its floats as attrs; optional (absent in files written before it existed,
                        which load with ``identifiability=None``; readers that predate it ignore it)
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from ._version import __version__
from .data import atomic_path
from .errors import CorruptDataError, DataError
from .estimators.params import AdaptiveParams, FilterParams, KFParams
from .identifiability import Identifiability
from .rom import BarycentricWeights, LinearInterpWeights, Lift, LinearROM, Models, PolytopicROM, SoftmaxWeights
from .sensors import PointSensors
from .tuning import Recipe

FORMAT = "dualest.Model/1"


def _json(o) -> str:
    def default(v):
        if isinstance(v, np.generic):
            return v.item()
        if isinstance(v, np.ndarray):
            return v.tolist()
        raise TypeError(f"not JSON-serialisable: {type(v).__name__}")

    return json.dumps(o, sort_keys=True, default=default)


def _weights_dict(w) -> dict:
    if isinstance(w, BarycentricWeights):  # the triangulation: its simplices' node indices
        return {"kind": "BarycentricWeights", "simplices": [list(s) for s in w.simplices]}
    return {"kind": type(w).__name__, **{k: float(v) for k, v in vars(w).items()}}


def _weights_from(d: dict):
    d = dict(d)
    kind = d.pop("kind")
    if kind == "BarycentricWeights":
        return BarycentricWeights(tuple(tuple(int(i) for i in s) for s in d.get("simplices", ())))
    cls = {"SoftmaxWeights": SoftmaxWeights, "LinearInterpWeights": LinearInterpWeights}[kind]
    return cls(**d)


def _param_bound(v):
    """A lift's stored ``p_lo`` / ``p_hi``: a float for a scalar parameter, an array ``(d,)`` for a vector one."""
    v = np.asarray(v, dtype=float)
    return float(v) if v.ndim == 0 else v


def _checksum(h5) -> str:
    sha = hashlib.sha256()
    names = []
    h5.visititems(lambda name, obj: names.append(name) if hasattr(obj, "dtype") else None)
    for name in sorted(names):
        a = np.ascontiguousarray(h5[name][()])
        sha.update(name.encode())
        sha.update(str(a.dtype).encode() + str(a.shape).encode())
        sha.update(a.tobytes())
    return sha.hexdigest()


def save(model, path, provenance: dict | None = None) -> Path:
    """Write ``model`` to ``path`` (atomically); returns the path."""
    import h5py

    path = Path(path)
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            rob, poly = model.models.robust, model.models.polytopic
            g = f.create_group("robust")
            for k in ("U", "A", "Q", "singular_values"):
                v = getattr(rob, k)
                if v is not None:
                    g[k] = np.asarray(v, dtype=float)
            g = f.create_group("polytopic")
            for k in ("operators", "params", "Q"):
                g[k] = np.asarray(getattr(poly, k), dtype=float)
            g.attrs["weights"] = _json(_weights_dict(poly.weights))
            g.attrs["fit_info"] = _json(poly.fit_info or {})
            for name, leaves in (("robust", model.params.robust), ("adaptive", model.params.adaptive)):
                g = f.create_group(f"filter/{name}")
                for k, v in leaves._asdict().items():
                    g[k] = np.asarray(v, dtype=float)
            if model.params.p_model_var is not None:
                f["filter/p_model_var"] = np.asarray(model.params.p_model_var, dtype=float)
            if model.params.bank_Q is not None:
                f["filter/bank_Q"] = np.asarray(model.params.bank_Q, dtype=float)
            seen = {}
            for est_id, lift in model.lifts.items():
                g = f.create_group(f"lifts/{est_id}")
                if id(lift) in seen:
                    g.attrs["shares"] = seen[id(lift)]
                    continue
                seen[id(lift)] = est_id
                g["B"] = np.asarray(lift.B, dtype=float)
                if lift.E is not None:
                    g["E"] = np.asarray(lift.E, dtype=float)
                g.attrs.update({"p_lo": lift.p_lo, "p_hi": lift.p_hi, "degree": int(lift.degree),
                                "quadratic": bool(lift.quadratic), "x_scale": float(lift.x_scale),
                                "notes": _json(list(lift.notes))})
                if lift.caps:
                    g.attrs["caps"] = np.asarray(lift.caps, dtype=np.int64)
            lay = dict(model.layout)
            g = f.create_group("layout")
            g.attrs["space"] = _json({"space_dims": list(lay.get("space_dims", ())),
                                      "space_shape": list(lay.get("space_shape", ())),
                                      "coord_dims": {k: list(v) for k, v in dict(lay.get("coord_dims", {})).items()},
                                      "param_names": list(lay.get("param_names", ()))})
            for k, v in dict(lay.get("coords", {})).items():
                v = np.asarray(v)
                if v.dtype.kind in "fiub":
                    g[f"coords/{k}"] = v
            ident = getattr(model, "identifiability", None)
            if ident is not None:
                g = f.create_group("identifiability")
                for fld in dataclasses.fields(ident):
                    v = getattr(ident, fld.name)
                    if isinstance(v, np.ndarray):
                        g[fld.name] = v.astype(np.int8) if v.dtype == bool else v
                    else:
                        g.attrs[fld.name] = v
            f.attrs.update({
                "format": FORMAT,
                "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                "dualest": __version__,
                "recipe": _json(model.recipe.to_dict()),
                "noise_std": float(model.noise_std),
                "sensors": _json({"indices": list(model.sensors.indices), "n_state": model.sensors.n_state}),
                "provenance": _json(provenance or {}),
            })
            f.attrs["checksum"] = _checksum(f)
    return path


def load(path) -> tuple[dict, dict]:
    """Read a model written by :func:`save`, verifying its format and checksum: the keyword arguments of
    :class:`dualest.model.Model`, and the file's ``created``/``dualest``/``provenance`` attributes."""
    import h5py

    path = Path(path)
    if not path.exists():
        raise DataError(f"no such model file: {path}")
    try:
        with h5py.File(path, "r") as f:
            fmt = f.attrs.get("format")
            if fmt != FORMAT:
                raise CorruptDataError(f"{path} is not a dualest model file (format={fmt!r}, expected {FORMAT!r})")
            if _checksum(f) != f.attrs.get("checksum"):
                raise CorruptDataError(f"checksum mismatch in {path}: the model file is corrupt")
            rd = lambda g: {k: g[k][()] for k in g}  # noqa: E731
            r = rd(f["robust"])
            robust = LinearROM(U=r["U"], A=r["A"], Q=r["Q"], singular_values=r.get("singular_values"))
            g = f["polytopic"]
            poly = PolytopicROM(U=robust.U, operators=g["operators"][()], params=g["params"][()], Q=g["Q"][()],
                                weights=_weights_from(json.loads(g.attrs["weights"])),
                                fit_info=json.loads(g.attrs["fit_info"]))
            fp = FilterParams(KFParams(**rd(f["filter/robust"])), AdaptiveParams(**rd(f["filter/adaptive"])),
                              f["filter/p_model_var"][()] if "p_model_var" in f["filter"] else None,
                              f["filter/bank_Q"][()] if "bank_Q" in f["filter"] else None)
            lifts = {}
            if "lifts" in f:
                for est_id, g in f["lifts"].items():
                    if "shares" in g.attrs:
                        continue
                    a = g.attrs
                    lifts[est_id] = Lift(g["B"][()], _param_bound(a["p_lo"]), _param_bound(a["p_hi"]),
                                         int(a["degree"]), bool(a["quadratic"]), float(a["x_scale"]), {},
                                         g["E"][()] if "E" in g else None,
                                         tuple(json.loads(a["notes"])) if "notes" in a else (),  # older files: none
                                         tuple(int(c) for c in a["caps"]) if "caps" in a else ())
                for est_id, g in f["lifts"].items():
                    if "shares" in g.attrs:
                        lifts[est_id] = lifts[str(g.attrs["shares"])]
            layout = {}
            if "layout" in f:
                sp = json.loads(f["layout"].attrs["space"])
                coords = {k: v[()] for k, v in f["layout/coords"].items()} if "coords" in f["layout"] else {}
                layout = {"coords": coords, "space_dims": tuple(sp["space_dims"]),
                          "space_shape": tuple(sp["space_shape"]),
                          "coord_dims": {k: tuple(v) for k, v in sp["coord_dims"].items() if k in coords},
                          "param_names": tuple(sp.get("param_names", ()))}
            ident = None
            if "identifiability" in f:
                g = f["identifiability"]
                names = {fld.name for fld in dataclasses.fields(Identifiability)}
                ident = Identifiability(**{k: g[k][()] for k in g if k in names},
                                        **{k: v for k, v in g.attrs.items() if k in names})
            s = json.loads(f.attrs["sensors"])
            parts = {"models": Models(robust, poly), "params": fp,
                     "recipe": Recipe.from_dict(json.loads(f.attrs["recipe"])),
                     "sensors": PointSensors(tuple(s["indices"]), int(s["n_state"])),
                     "noise_std": float(f.attrs["noise_std"]), "lifts": lifts, "layout": layout,
                     "identifiability": ident}
            info = {k: f.attrs[k] for k in ("created", "dualest")} | {"provenance": json.loads(f.attrs["provenance"])}
    except (CorruptDataError, DataError):
        raise
    except Exception as exc:  # truncated, not HDF5, missing groups, ...
        raise CorruptDataError(f"cannot read model file {path}: {exc}") from exc
    return parts, info
