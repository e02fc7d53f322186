"""Fixtures shared by the evaluation tests: one small simulated dataset and its serial evaluation.

Session-scoped: recording and scoring it take tens of seconds, so every module that needs them
(the serial evaluation tests and the Dask ones) shares one copy. It is recorded on two local workers
(the files do not depend on the worker count: tests/rig/dataset/test_dataset_dask.py).
"""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def phantom_dataset(tmp_path_factory):
    """A natural-motion baseline, a static and a pumped poke session and a no-contact control (320×240)."""
    from rig.dataset import DatasetConfig, SessionSpec, generate_dataset
    from rig.execution import ExecutionConfig

    short = ("protocol.lead_in_s=1.2", "protocol.rest_s=0.8", "defaults={}")
    specs = [
        SessionSpec(name="phantom_natural", environment="phantom", role="modes", protocol="natural_motion",
                    experiment="natural_motion", variant="pumping", overrides=("protocol.lead_in_s=3.5",), seed=1),
        SessionSpec(name="phantom_01_force_scale_static", environment="phantom", role="poke", protocol="force_scale",
                    experiment="force_scale", variant="static", force_type="normal", seed=2, overrides=short + (
                        "trials=[{point_mm = [0.0, 0.0], force_n = 3.0, lock_s = 0.6},"
                        " {point_mm = [0.0, 0.0], force_n = 6.0, lock_s = 0.6}]",)),
        SessionSpec(name="phantom_02_breathing_noise_pumping", environment="phantom", role="poke",
                    protocol="breathing_noise", experiment="breathing_noise", variant="pumping", force_type="normal",
                    seed=3, overrides=short + ("trials=[{point_mm = [0.0, 0.0], depth_mm = 2.5, lock_s = 1.2}]",)),
        SessionSpec(name="phantom_control_static", environment="phantom", role="control", protocol="natural_motion",
                    experiment="control", variant="static", overrides=("pumping.enabled=false", "protocol.lead_in_s=1.5"),
                    seed=4),
    ]  # fmt: skip
    root = tmp_path_factory.mktemp("dataset")
    generate_dataset(root, DatasetConfig(size="small", natural_s=3.5, environments=("phantom",)), specs=specs,
                     log=lambda line: None, execution=ExecutionConfig(workers=2, progress=False))  # fmt: skip
    return root


@pytest.fixture(scope="session")
def evaluation(phantom_dataset):
    """Its serial evaluation (in this process), the reference of the distributed runs."""
    from surgemod.evaluation.evaluate import evaluate_dataset

    return evaluate_dataset(phantom_dataset, phantom_dataset / "report", log=lambda line: None)
