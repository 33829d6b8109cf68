"""`hil operator`: the operator console on the CAN bus, for running the daemon and the emulator by hand.

One console process (`hil operator console`) is the bus's OPER node: it sends OPERATOR_CMD (SecOC, with the
operator's key) and ESTOP at their DBC period and at once on a change, holds ENABLE as the dead-man switch,
and reads CTRL_STATUS and the joint encoders. The one-shot commands (`enable`, `disable`, `reset`, `estop`,
`release`, `move`, `status`) talk to it over a local Unix socket and print one line: what the controller
did, or why it was refused. Why one process: the console is one node with one E2E counter and one SecOC
freshness value per message, and ENABLE must be held while the arm is enabled; a short-lived command
that sent a frame and exited would drop the heartbeat (OPER_TIMEOUT) and start each frame out of step.
"""
