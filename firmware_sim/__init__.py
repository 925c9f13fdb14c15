"""The steering controller's firmware on a cycle-accurate MCU model (knows no physics).

``FirmwareNode`` (:mod:`firmware_sim.node`) is the CAN node: the MCU (:mod:`firmware_sim.mcu`:
clock, scheduler, CAN controllers, ADC, PWM, watchdog) running the tasks of the one registry
(:mod:`firmware_sim.tasks`, one module per task with its receive/start/finish glue and its
configuration section). ``load_firmware_config`` (:mod:`firmware_sim.config`) reads
``firmware.toml``, its sections collected from the registry.
"""

from firmware_sim.config import FirmwareConfig, load_firmware_config

__all__ = ["FirmwareConfig", "FirmwareNode", "load_firmware_config"]


def __getattr__(name: str):
    if name == "FirmwareNode":  # imported on use: it pulls in the dbc codec
        from firmware_sim.node import FirmwareNode

        return FirmwareNode
    raise AttributeError(name)
