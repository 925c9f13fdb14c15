"""The steering controller's firmware on a cycle-accurate MCU model (knows no physics).

``FirmwareNode`` (:mod:`firmware_sim.node`) is the CAN node; ``load_firmware_config``
(:mod:`firmware_sim.config`) reads ``firmware.toml``. One module per task: ``lvdt_loop``,
``sasa_filter``, ``steering_angle_loop``, ``gps_target``, ``cutoff_logic``; the MCU in ``mcu``,
``scheduler``, ``can_controller``, ``adc``, ``pwm``.
"""

from firmware_sim.config import FirmwareConfig, load_firmware_config

__all__ = ["FirmwareConfig", "FirmwareNode", "load_firmware_config"]


def __getattr__(name: str):
    if name == "FirmwareNode":  # imported on use: it pulls in the dbc codec
        from firmware_sim.node import FirmwareNode

        return FirmwareNode
    raise AttributeError(name)
