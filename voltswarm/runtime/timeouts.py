"""The swarm's timeouts and grace periods, in one table: each with its unit (in its name) and why it is that long.

Every process of a run reads them from here, so that a component's wait and the coordinator's patience with it
are chosen together. Times are wall-clock seconds unless the name says otherwise.
"""

from __future__ import annotations

# -- Zenoh transports (every session, `voltswarm.runtime.bus`) ------------------------------------------------
LEASE_MS = 1000
"""Real time: a peer that sends nothing (not even keep-alives) for this long is dropped: a hung process is seen gone
within about a second, and a component back from a pause this long knows its peers dropped it."""
BLOCK_CLOSE_US = 500_000
"""Real time: a BLOCK message that cannot be queued to a peer for this long (that peer stopped reading) closes the
transport to it: Zenoh's default (5 s) holds up the sending thread, which also sends the keep-alives, long enough for
the other peers' leases to expire (docs/concepts/swarm.md, Process faults: What Zenoh needed)."""
LOCKSTEP_LEASE_MS = 30_000
"""Lockstep: every step waits for every component anyway, so a peer is dropped only after this long without a word:
a process starved of CPU or paused for seconds keeps its transports and loses no message (with the real-time lease
of 1 s, such a process lost queued messages, and the run waited 60 s for them). A process that dies is seen at once
(its sockets close, and the launcher sees it exit)."""
LOCKSTEP_BLOCK_CLOSE_US = 30_000_000
"""Lockstep: as long as the lease, for the same reason: a reader that stops for a while is waited for."""

# -- starting -------------------------------------------------------------------------------------------------
STARTUP_S = 60.0
"""How long the processes of a local run may take to come up (`voltswarm run --timeout`, and a component's wait for
its coordinator and peers): an interpreter start, the imports and the mesh, with room for a loaded machine."""
SLOW_START_S = 15.0
"""A component still waiting this long for its peers' subscribers says so in its log, with the keys and its peer
count: a start on a calm machine takes a few seconds, and the launcher's own message comes only at STARTUP_S."""
RECORD_STARTUP_S = 600.0
"""The same for `voltswarm record`, whose components a person starts by hand in other shells or on other hosts."""
TIMEOUT_MAX_S = 3600.0
"""The longest --timeout any command takes: an hour to start components by hand; a wait longer than that is a hang."""
START_LEAD_S = 0.05
"""Real time: step 0 begins this long after the go, so that every agent is waiting for it when it comes."""
VIEWER_START_S = 30.0
"""How long the Rerun viewer may take to listen on its port."""

# -- running --------------------------------------------------------------------------------------------------
STALL_S = 60.0
"""No trace row and no report for this long while the run should progress: something hangs, and the run ends with
exit 3 naming what it still waits for."""
RESEND_S = 0.5
"""Lockstep: a step whose set points have not all come for this long sends its measurement again (a message may
have been lost with a transport); an agent that already answered sends its set point again."""
REJOIN_ASK_S = 0.5
"""A restarted or resumed agent that has waited this long for its link states asks the topology controller again:
its request or the answer may have gone with a transport that was closing."""
REJOIN_DROP_S = 0.5
"""An agent back from a pause first waits up to this long to see its peers drop it (until then it still sends into
transports that are closing)."""
REJOIN_S = 5.0
"""... and then up to this long for them to have it back before it goes on regardless."""
COORDINATOR_GRACE_S = 10.0
"""A component whose coordinator's liveliness token has been gone this long stops (the launcher's own children also
die with it): longer than a pause of the launcher that the recorder recovers from (a real-time run keeps going; the
rows it missed come from the publishers' caches, `voltswarm.runtime.bus`), short enough to leave no orphan behind."""

# -- faults (the launcher performs them, `voltswarm.engines.swarm.injector`) ------------------------------------
FAULT_WAIT_S = 10.0
"""At most this long for a killed process's token to go, or, in lockstep, for its trace rows before the kill."""
RESUME_GRACE_S = 10.0
"""A resumed process has this long for its liveliness token to come back before it counts as gone."""
FAULT_LATE_S = 1.0
"""Real time: a planned operation the plant server has not asked for this long after its step is done anyway (the
plant may be the process that is behind)."""

# -- ending ---------------------------------------------------------------------------------------------------
LINGER_S = 10.0
"""After its last report a component waits at most this long for the coordinator's bye, so that the report is not
lost with a session closed too early."""
HALT_WAIT_S = 2.5
"""After an interrupt, how long the final reports may take before the launcher stops the processes anyway."""
GONE_GRACE_S = 2.0
"""A component that left may still have its last report on the way for this long."""
LATE_RESTART_S = 5.0
"""After the plant's final report, how long a restarted agent that has sent no trace row yet is awaited."""
FINAL_REPORTS_S = 5.0
"""Once every trace row and the plant's final report are in, how long the others' final reports may keep the run
waiting with none of them coming: a component that was paused or cut off may never send its own; the run then ends
without it and its summary says whose are missing."""
STOP_GRACE_S = 3.0
"""The launcher's SIGTERM to a component, then this long for it to close its session and exit before SIGKILL."""
