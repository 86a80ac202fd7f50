"""endotwin: the digital twin of a robotic flexible endoscope, from Python.

* ``endotwin.make(scenario, seed=..., method=...)``: a ``gymnasium.Env`` over the twin;
* ``endotwin.Navigator``: the paper's controllers, as a policy over that environment;
* ``endotwin.sweep(...)``: the paper's Table I experiment, one Ray task per trial.

The engine is the Rust library (``endotwin::env``, ``endotwin::experiment``); this package
is a thin binding.
"""

import os as _os
from pathlib import Path as _Path

# The shipped scenarios and assets (VDEN weights, phantoms) inside the package, so an installed
# package needs no source checkout (the Rust side reads ENDOTWIN_DATA; see src/data.rs).
_data = _Path(__file__).resolve().parent / "data"
if (_data / "scenarios").is_dir() and "ENDOTWIN_DATA" not in _os.environ:
    _os.environ["ENDOTWIN_DATA"] = str(_data)

from . import _endotwin  # noqa: E402
from .env import DEFAULT_REWARD, EndotwinEnv, make
from .navigator import Navigator, run_episode
from .sweep import sweep

__all__ = ["make", "EndotwinEnv", "Navigator", "run_episode", "sweep", "DEFAULT_REWARD"]
