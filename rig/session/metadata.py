"""What a session file says about itself: the metadata records and the attached source files.

Written once when the session opens, so a recording can be understood (and re-run) without the
bench: the protocol as parsed and as written, the flat parameters the catalogue filters on, the
bench config, the software versions, and the protocol, bench and calibration files as attachments.
"""

from __future__ import annotations

import contextlib
import json
import platform
from collections.abc import Mapping, Sequence
from dataclasses import asdict
from typing import Any

from rig.bench_config import BenchConfig
from rig.protocol.spec import Protocol
from rig.record.recorder import Recorder

__all__ = ["attach_session_files", "package_versions", "session_metadata"]


def session_metadata(
    protocol: Protocol,
    bench: BenchConfig,
    *,
    backend: str,
    seed: int,
    phantom_config: Any,
    tags: Mapping[str, Any],
    faults: Sequence[Any],
    versions: Mapping[str, str],
) -> dict[str, dict[str, Any]]:
    """The ``protocol``, ``parameters``, ``session`` and ``versions`` metadata records of a session.

    :param backend: ``sim``, ``mixed`` or ``real``; ``seed``: the sim twins' seed.
    :param phantom_config: the sim phantom's config (None on a real bench); its fields become
        ``phantom.<field>`` parameters.
    :param tags: recorded as ``tag.<key>`` parameters; ``faults``: the injected sim faults.
    :param versions: package → version of the software that recorded the session.
    """
    p = protocol
    params: dict[str, Any] = {"protocol": p.name, "seed": seed, "backend": backend, **p.parameters()}
    if phantom_config is not None:
        params.update({f"phantom.{k}": v for k, v in asdict(phantom_config).items() if k != "extra"})
    params.update({f"tag.{k}": v for k, v in tags.items()})
    if faults:
        params["faults"] = [f"{f.kind.value}@{f.phase or f.at_s}" for f in faults]
    return {
        "protocol": {
            "name": p.name,
            "experiment": p.experiment.value,
            "summary": p.summary(),
            "source": p.source,
            "mapping": json.dumps(p.to_mapping(), sort_keys=True),
            "toml": p.source_text or "",
        },
        "parameters": params,
        "session": {
            "backend": backend,
            "seed": seed,
            "bench": json.dumps(bench.to_mapping(), default=str),
            "control_rate_hz": bench.control_rate_hz,
            "tags": json.dumps(dict(tags), default=str),
        },
        "versions": dict(versions),
    }


def attach_session_files(rec: Recorder, protocol: Protocol, bench: BenchConfig) -> None:
    """The protocol and bench files and the calibration bundle travel with the session."""
    for name, text in (("protocol.toml", protocol.source_text), ("bench.toml", bench.source_text)):
        if text:
            rec.add_attachment(name, text.encode("utf-8"), "application/toml")
    bundle = bench.calibration
    if bundle is not None:
        files = [bundle] if bundle.is_file() else sorted(f for f in bundle.iterdir() if f.is_file())
        for f in files:
            rec.add_attachment(f"calibration/{f.name}", f.read_bytes())


def package_versions() -> dict[str, str]:
    """The versions of the software that records a session (``versions`` metadata, dataset manifests)."""
    import mcap
    import numpy

    from rig import __version__

    out = {
        "surgebench": __version__,
        "mcap": mcap.__version__,
        "numpy": numpy.__version__,
        "python": platform.python_version(),
    }
    with contextlib.suppress(ImportError):
        import mujoco

        out["mujoco"] = mujoco.__version__
    return out
