"""The real-time HIL: the executor (:mod:`.realtime`), a run of both nodes in their own
processes (:mod:`.run`), the buses (:mod:`.buses`), the nodes and their timing (:mod:`.nodes`),
the preflight, the machine's timing floor (:mod:`.rt_floor`), the bus monitor and the SocketCAN
test VM (:mod:`.vcan_vm`)."""
