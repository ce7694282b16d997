"""A pickle reader that cannot run code, for GMR motion pickles
(:func:`rbfm_sdk.motion_files.read_motion`)."""

from __future__ import annotations

import importlib
import pickle
from pathlib import Path
from typing import Any

from rbfm_sdk.errors import MotionFileError


class SafeUnpickler(pickle.Unpickler):
    """Unpickles numpy arrays and scalars and builtin containers, nothing else.

    Plain data (dict, list, tuple, str, bytes, numbers, None, bool) needs no global; a numpy
    array needs the few reconstruction functions below. Any other global — ``os.system``,
    ``builtins.eval``, ``subprocess.Popen``, a user class with a ``__reduce__`` — raises
    :class:`pickle.UnpicklingError` *before* it is looked up, let alone called."""

    ALLOWED = frozenset({
        ("numpy._core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "scalar"),
        ("numpy._core.numeric", "_frombuffer"), ("numpy", "ndarray"), ("numpy", "dtype"),
        ("_codecs", "encode"),  # protocol <= 2 pickles carry array bytes through it
        ("collections", "OrderedDict"),
    })

    def find_class(self, module: str, name: str) -> Any:
        canonical = module.replace("numpy.core.", "numpy._core.", 1)  # numpy 1.x pickles
        if (canonical, name) not in self.ALLOWED:
            raise pickle.UnpicklingError(
                f"refused to load global {module}.{name}: only numpy arrays, numpy scalars "
                f"and builtin containers are read (a pickle can run code)")
        try:
            mod = importlib.import_module(canonical)
        except ImportError:  # numpy 1.x here: the old module name
            mod = importlib.import_module(module)
        return getattr(mod, name)


def safe_unpickle(path: Path) -> Any:
    """The pickled object of ``path`` through :class:`SafeUnpickler`; any failure is a
    :class:`MotionFileError` naming the file."""
    try:
        with path.open("rb") as f:
            return SafeUnpickler(f).load()
    except pickle.UnpicklingError as exc:
        raise MotionFileError(f"{path.name}: {exc}") from None
    except OSError as exc:
        raise MotionFileError(f"{path.name}: cannot read: {exc}") from exc
    except Exception as exc:  # noqa: BLE001 - truncated/garbled data raises anything
        raise MotionFileError(f"{path.name}: cannot unpickle: {type(exc).__name__}: "
                              f"{exc}") from None
