"""Test-sized training config of the end-to-end fixtures (see conftest.py)."""

from __future__ import annotations

import dataclasses

# Sized for the test suite: a few hundred landmarks, a small table, a short schedule.
E2E_CONFIG_OVERRIDES = {
    "surface_samples": 30_000,
    "landmarks": 600,
    "max_steps": 600,
    "log2_table_size": 15,
}


def e2e_train_config():
    from splatloc_train.field import DistillConfig, FieldConfig
    from splatloc_train.landmarks import SelectionConfig
    from splatloc_train.train import TrainConfig

    o = E2E_CONFIG_OVERRIDES
    return dataclasses.replace(
        TrainConfig(),
        surface_samples=o["surface_samples"],
        field=FieldConfig(log2_table_size=o["log2_table_size"]),
        distill=DistillConfig(max_steps=o["max_steps"], check_every=100),
        selection=SelectionConfig(n_landmarks=o["landmarks"]),
    )
