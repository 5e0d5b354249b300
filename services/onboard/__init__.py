"""The onboard processes and what they share: the bus, the scheduler, the rover, the journal.

Each runnable process has ``main(settings)`` and holds its Zenoh session in a ``with`` block:
the scheduler (``scheduler``, its pure core ``scheduler_state``, its team-mates' news
``scheduler_team``), the simulated rover (``rover_sim``, ``rover_camera``, ``rover_outbox``) and
the ground station (``ground_station``). What they share: the bus (``bus``: sessions, key
expressions, access control; the only place that spells a Zenoh key), certificates
(``certs``), the mission clock (``clock``), fault injection (``faults``), the journal
(``journal``, ``mission_state``) and how a process stops (``signals``).
"""
