"""mowerd-ntrip: the RTK correction client, a process (and systemd unit) of its own.

It logs in to an NTRIP caster, writes the RTCM3 stream to the receiver's correction port
and publishes its state for mowerd (``drivers.gnss.corrections``); see docs/ntrip.md.
"""
