"""The pure control period: values and time in, values out.

:class:`daemon.core.loop.GuidanceCore` runs one period over the ports it is given
(a bus, a GNSS source, the time ``now``); nothing here opens a port, reads a clock,
touches a file or a socket.  The same core runs on the mower, in both SILs and in
replay.
"""
