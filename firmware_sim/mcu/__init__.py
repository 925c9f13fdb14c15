"""The MCU model the firmware runs on: knows no task and no physics.

- :mod:`firmware_sim.mcu.mcu`: :class:`Mcu`, the CPU clock and timer tick, the walk of the
  tabulated schedule, the watchdog, fault injection (hung main loop, stalled CPU);
- :mod:`firmware_sim.mcu.scheduler`: fixed-priority preemptive scheduling, exact in cycles
  (admission by utilisation and response-time analysis, the tabulated hyperperiod);
- :mod:`firmware_sim.mcu.can_controller`: acceptance filters, RX FIFO, TX priority queue;
- :mod:`firmware_sim.mcu.adc`, :mod:`firmware_sim.mcu.pwm`: quantisation of the LVDT input
  and of the solenoid drive.
"""

from firmware_sim.mcu.mcu import Mcu

__all__ = ["Mcu"]
