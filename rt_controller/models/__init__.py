"""Crane models of the controller, in a registry keyed by the protocol's model name.

    model = create_model("kbc7")                  # packaged configs/crane/kbc7.toml
    model = create_model("kbc7", crane_file=path, dynamics="interpreted")
    model = create_model("kbc9")                  # the 9-DOF crane (hook + payload double pendulum)

Every entry implements rt_controller.models.base.CraneModel; tests/test_model_contract.py
runs one contract suite over every registered model. Creating a model compiles (or loads
from the cache) its equations of motion: not real-time safe.
"""

from __future__ import annotations

from pathlib import Path

from .base import CraneModel
from .compiled import pin_sources
from .kbc7 import Kbc7Model
from .kbc7 import dynamics as _d7
from .kbc7 import model as _m7
from .kbc9 import Kbc9Model
from .kbc9 import dynamics as _d9

pin_sources(*_d7.KBC7.files, *_d9.KBC9.files, _m7.__file__)  # the model libraries' keys: the code imported

MODELS: dict[str, type[CraneModel]] = {"kbc7": Kbc7Model, "kbc9": Kbc9Model}
"""Registered crane models (protocol model name -> class with ``from_config(path, **kw)``)."""


def create_model(name: str = "kbc7", crane_file: str | Path | None = None, **kw) -> CraneModel:
    """The model ``name`` built from ``crane_file`` (default: the packaged crane/NAME.toml)."""
    try:
        cls = MODELS[name]
    except KeyError:
        raise ValueError(f"crane model {name!r}: not registered (known: {', '.join(MODELS)})") from None
    return cls.from_config(crane_file, **kw)  # type: ignore[attr-defined]


__all__ = ["MODELS", "CraneModel", "create_model"]
