"""Every public module, class and function of the package has a docstring."""

from __future__ import annotations

import importlib
import inspect
import pkgutil

import pneumodel


def _modules():
    for info in pkgutil.walk_packages(pneumodel.__path__, "pneumodel."):
        if not info.name.endswith("__main__"):
            yield importlib.import_module(info.name)


def test_public_api_is_documented():
    missing = []
    for module in _modules():
        if not (module.__doc__ or "").strip():
            missing.append(module.__name__)
        for name, obj in vars(module).items():
            if name.startswith("_") or getattr(obj, "__module__", None) != module.__name__:
                continue
            public = inspect.isfunction(obj) or inspect.isclass(obj)
            if public and not (obj.__doc__ or "").strip():
                missing.append(f"{module.__name__}.{name}")
    assert missing == []
