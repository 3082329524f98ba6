"""The plant FMUs (C sources, build and reference results). See fmu/README.md.

``from r4cosim.fmu import ensure_fmu`` etc. re-export :mod:`r4cosim.fmu.build` (imported lazily,
so that ``python -m r4cosim.fmu.build`` runs cleanly)."""

__all__ = ["MODELS", "FMUBuildError", "build_fmu", "default_build_dir", "ensure_fmu"]


def __getattr__(name):
    if name in __all__:
        from r4cosim.fmu import build
        return getattr(build, name)
    raise AttributeError(f"module 'r4cosim.fmu' has no attribute {name!r}")
