"""The buses nodes run on: in virtual time (:mod:`dbc.bus.virtual_time`: bit timing,
arbitration, faults, the lock-step executor) and on any python-can bus (:mod:`dbc.bus.pycan`:
opening a bus, what counts as a simulated one; :mod:`dbc.bus.wire`: the raw socket I/O of the
real-time hot path on udp_multicast and SocketCAN)."""
