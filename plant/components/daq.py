"""The data acquisition of the paper's test rig and of the tractor's sensors: which channels the
DAQ records, each sensor's noise, resolution and sample rate, and the hydraulic power channel
(paper Eq. 1, the supply-side hose's pressure times flow over the efficiency). The sensor models
that use them are in :mod:`plant.sensors`.
"""

from __future__ import annotations

from plant.declare import DEG, LPM, Declaration, Param, Slot

#: the DAQ's hose channels (the sensor effects act on one of them each)
DAQ_CHANNELS = ("pressure_a", "pressure_b", "flow_a", "flow_b")

DECLARATION = Declaration(
    "daq",
    params=(
        Param("power.efficiency", "-", 1.0, 0.1, 1.0, doc="hydraulic power, paper Eq. 1"),
        # the datasheet-like defaults of the parameter file
        Param("sensors.lvdt_noise", "mm", 1e-3, 0.0, 1.0, 0.005),
        Param("sensors.lvdt_resolution", "mm", 1e-3, 0.0, 1.0, 0.001),
        Param("sensors.lvdt_rate", "Hz", 1.0, 1.0, 100000.0, 1000.0),
        Param("sensors.wheel_angle_noise", "deg", DEG, 0.0, 5.0, 0.05),
        Param("sensors.wheel_angle_resolution", "deg", DEG, 0.0, 5.0, 0.1),
        Param("sensors.wheel_angle_rate", "Hz", 1.0, 1.0, 10000.0, 100.0),
        Param("sensors.sasa_noise", "deg", DEG, 0.0, 5.0, 0.05),
        Param("sensors.sasa_resolution", "deg", DEG, 0.0, 5.0, 0.1),
        Param("sensors.sasa_rate", "Hz", 1.0, 1.0, 10000.0, 100.0),
        Param("sensors.pressure_noise", "bar", 1e5, 0.0, 10.0, 0.1),
        Param("sensors.pressure_resolution", "bar", 1e5, 0.0, 10.0, 0.01),
        Param("sensors.flow_noise", "L/min", LPM, 0.0, 5.0, 0.05),
        Param("sensors.flow_resolution", "L/min", LPM, 0.0, 5.0, 0.01),
        Param("sensors.daq_rate", "Hz", 1.0, 1.0, 100000.0, 1000.0),
    ),
    outputs=(Slot("hydraulic_power", "W", "paper Eq. 1 on the supply-side hose"),),
)
