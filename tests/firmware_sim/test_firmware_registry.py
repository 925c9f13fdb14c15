"""The firmware task registry: one table that the configuration and the node both read."""

import dataclasses

import pytest

import firmware_sim.node as node_mod
from dbc.errors import ConfigError
from firmware_sim.config import FirmwareConfig, load_firmware_config
from firmware_sim.node import FirmwareNode
from firmware_sim.tasks.registry import TASKS
from firmware_sim.tasks.sasa_filter import SasaFilterTask


def test_configuration_is_collected_from_the_registry():
    cfg = load_firmware_config()
    assert set(cfg.tasks) == set(TASKS)
    fields = {f.name: f.type for f in dataclasses.fields(FirmwareConfig)}
    for name, task in TASKS.items():
        if task.config is not None:
            assert fields[name] is task.config
            assert isinstance(getattr(cfg, name), task.config)


def test_node_runs_the_registry_in_priority_order_and_merges_their_handlers():
    fw = FirmwareNode()
    prio = [fw.cfg.tasks[n].priority for n in fw.tasks]
    assert prio == sorted(prio) and list(fw.tasks) == fw.mcu.names
    # every message a task consumes is in the mailbox; each has exactly one consumer
    consumed = [m for t in fw.tasks.values() for m in t.handlers()]
    assert sorted(consumed) == sorted(fw.rx_t) and len(consumed) == len(set(consumed))
    assert {"LVDT", "VDC2", "EEC1", "GuidanceSystemCmd"} <= set(fw.rx_t)


def test_a_message_with_two_consumers_is_refused(monkeypatch):
    class Greedy(SasaFilterTask):
        def handlers(self):
            return {**super().handlers(), "LVDT": lambda dec, t: None}

    monkeypatch.setitem(node_mod.TASKS, "sasa_filter", Greedy)
    with pytest.raises(ConfigError, match="'LVDT' is claimed by lvdt_loop and sasa_filter"):
        FirmwareNode()


def test_a_task_sending_on_every_job_must_run_at_the_message_cycle():
    cfg = load_firmware_config(overrides={"tasks": {"steering_angle_loop": {"period_s": 0.005}}})
    msg = r"steering_angle_loop.period_s = 0.005 must be the DBC cycle of EHPV_SpoolSetpoint"
    with pytest.raises(ConfigError, match=msg):
        FirmwareNode(cfg)
