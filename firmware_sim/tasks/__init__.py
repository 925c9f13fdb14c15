"""The firmware tasks, one per module, each with its own CAN glue.

Every module here (except :mod:`~firmware_sim.tasks.base` and
:mod:`~firmware_sim.tasks.registry`) holds one periodic task: its logic, its configuration
section (if it has one) and a :class:`~firmware_sim.tasks.base.Task` subclass, named by the
module's ``TASK``, that receives the messages it consumes, reads its inputs at its job's start
and publishes its outputs (and queues its frames) at its finish.
:data:`firmware_sim.tasks.registry.TASKS` is the one table of them, found here; the node and
the configuration both read it.
"""
