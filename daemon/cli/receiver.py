"""``mowerctl receiver configure``: set a u-blox ZED-F9P up for mowerd and mowerd-ntrip.

What mowerd needs on its port (USB or UART1): GGA every epoch at ``--rate-hz`` (10 Hz),
RMC, VTG and GST every epoch, high-precision NMEA, nothing else (GSA / GSV / GLL off, so
10 Hz fits the line). What mowerd-ntrip needs on UART2 (docs/ntrip.md): RTCM3 in, GGA out
once every ``--gga-interval-s``, no other NMEA. The configuration goes as UBX CFG-VALSET
messages built by pyubx2 (``pip install 'mowerd[receiver]'``), one per group, into RAM,
battery-backed RAM and flash (``--layers``), each answered by the receiver with
UBX-ACK-ACK; a NAK or no answer within ``--timeout`` ends the command with the message
that failed. ``--dry-run`` prints the messages (pyubx2's text and the bytes in hex) and
touches no port. See docs/receivers.md (also for the heading: two antennas).

Exit status: 0 configured (or dry run), 1 the receiver refused a message (NAK), 2 a port
or argument error, 3 no answer.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

EXIT_NAK, EXIT_LOCAL, EXIT_NO_ANSWER = 1, 2, 3
LAYERS = {"ram": 1, "bbr": 2, "flash": 4}  # pyubx2's SET_LAYER_RAM / _BBR / _FLASH
OUTPUT_PORTS = ("usb", "uart1")
UNWANTED = ("GSA", "GSV", "GLL", "GNS", "ZDA")  # off where mowerd reads (and on UART2)
WANTED = ("GGA", "RMC", "VTG", "GST")


def add_parser(subparsers: Any) -> None:
    receiver = subparsers.add_parser("receiver", help="set up the RTK receiver",
                                     description=__doc__)
    sub = receiver.add_subparsers(dest="receiver_command", required=True)
    p = sub.add_parser("configure", help="send the u-blox ZED-F9P its configuration "
                       "(CFG-VALSET)", description=__doc__)
    p.add_argument("--port", help="the receiver's serial port (any of its ports that takes "
                   "UBX in; usually the one mowerd reads)")
    p.add_argument("--baud", type=int, default=115200, help="its baud rate now (default "
                   "115200; USB ignores it)")
    p.add_argument("--output", choices=OUTPUT_PORTS, default="usb",
                   help="the receiver port mowerd reads (default usb)")
    p.add_argument("--output-baud", type=int, default=115200,
                   help="with --output uart1: its baud rate (default 115200; 10 Hz of GGA, "
                        "RMC, VTG, GST need more than the factory 38400); sent last")
    p.add_argument("--rate-hz", type=float, default=10.0, help="navigation rate (default 10)")
    p.add_argument("--corrections-baud", type=int, default=115200,
                   help="UART2's baud rate, mowerd-ntrip's receiver.baud (default 115200)")
    p.add_argument("--gga-interval-s", type=int, default=1,
                   help="GGA on UART2 for the caster every this many seconds (default 1)")
    p.add_argument("--layers", default="ram,bbr,flash",
                   help="where the receiver keeps it: ram, bbr, flash, comma-separated "
                        "(default all three: it survives a power cycle)")
    p.add_argument("--timeout", type=float, default=3.0, metavar="S",
                   help="seconds to wait for each ACK (default 3)")
    p.add_argument("--dry-run", action="store_true",
                   help="print the messages, open no port")
    p.set_defaults(func=run)


def configuration(*, output: str = "usb", rate_hz: float = 10.0, output_baud: int = 115200,
                  corrections_baud: int = 115200, gga_interval_s: int = 1
                  ) -> list[tuple[str, list[tuple[str, int]]]]:
    """(what, [(CFG key, value), ...]) per message, in the order they are sent; a port's
    baud rate comes last (the receiver switches after its ACK)."""
    if output not in OUTPUT_PORTS:
        raise ValueError(f"--output must be one of {OUTPUT_PORTS}, got {output!r}")
    if not 1.0 <= rate_hz <= 25.0:
        raise ValueError(f"--rate-hz must be within [1, 25], got {rate_hz:g}")
    meas_ms = round(1000.0 / rate_hz)
    if abs(1000.0 / meas_ms - rate_hz) > 1e-6:
        raise ValueError(f"--rate-hz {rate_hz:g} is not a whole number of milliseconds")
    if not 1 <= gga_interval_s * rate_hz <= 255:
        raise ValueError("--gga-interval-s x --rate-hz must be within [1, 255] epochs")
    port = output.upper()
    messages = [
        ("navigation rate and NMEA format", [
            ("CFG_RATE_MEAS", meas_ms), ("CFG_RATE_NAV", 1),
            ("CFG_NMEA_HIGHPREC", 1),  # 7 decimals of minutes: mm, as RTK needs
        ]),
        (f"NMEA for mowerd on {port}", [
            (f"CFG_{port}OUTPROT_NMEA", 1),
            *((f"CFG_MSGOUT_NMEA_ID_{m}_{port}", 1) for m in WANTED),
            *((f"CFG_MSGOUT_NMEA_ID_{m}_{port}", 0) for m in UNWANTED),
        ]),
        ("UART2 for mowerd-ntrip: RTCM3 in, GGA out", [
            ("CFG_UART2INPROT_RTCM3X", 1), ("CFG_UART2OUTPROT_NMEA", 1),
            ("CFG_MSGOUT_NMEA_ID_GGA_UART2", round(gga_interval_s * rate_hz)),
            *((f"CFG_MSGOUT_NMEA_ID_{m}_UART2", 0) for m in (*WANTED[1:], *UNWANTED)),
        ]),
        ("UART2 baud rate", [("CFG_UART2_BAUDRATE", corrections_baud)]),
    ]
    if output == "uart1":
        messages.append(("UART1 baud rate", [("CFG_UART1_BAUDRATE", output_baud)]))
    return messages


def _layers(text: str) -> int:
    names = [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in LAYERS]
    if unknown or not names:
        raise ValueError(f"--layers: {', '.join(unknown) or 'none given'}; "
                         f"choose from {', '.join(LAYERS)}")
    return sum(LAYERS[n] for n in set(names))


def _wait_ack(stream: Any, timeout_s: float) -> bool | None:
    """True on ACK-ACK for CFG-VALSET, False on ACK-NAK, None when nothing came in time."""
    from pyubx2 import UBX_PROTOCOL, UBXReader

    reader = UBXReader(stream, protfilter=UBX_PROTOCOL, quitonerror=0)
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        _, msg = reader.read()
        if msg is None:
            continue
        if msg.identity in ("ACK-ACK", "ACK-NAK") and msg.clsID == 0x06 and msg.msgID == 0x8A:
            return msg.identity == "ACK-ACK"
    return None


def run(args: argparse.Namespace) -> int:
    try:
        from pyubx2 import UBXMessage
    except ImportError:
        print("mowerctl: receiver configure needs pyubx2: pip install 'mowerd[receiver]'",
              file=sys.stderr)
        return EXIT_LOCAL
    try:
        layers = _layers(args.layers)
        plan = configuration(output=args.output, rate_hz=args.rate_hz,
                             output_baud=args.output_baud,
                             corrections_baud=args.corrections_baud,
                             gga_interval_s=args.gga_interval_s)
    except ValueError as exc:
        print(f"mowerctl: {exc}", file=sys.stderr)
        return EXIT_LOCAL
    messages = [(what, UBXMessage.config_set(layers, 0, items)) for what, items in plan]
    if args.dry_run:
        for what, msg in messages:
            print(f"# {what}\n{msg}\n{msg.serialize().hex()}")
        return 0
    if not args.port:
        print("mowerctl: receiver configure needs --port (or --dry-run)", file=sys.stderr)
        return EXIT_LOCAL
    import serial

    try:
        port = serial.serial_for_url(args.port, baudrate=args.baud, timeout=0.1)
    except (serial.SerialException, OSError, ValueError) as exc:
        print(f"mowerctl: cannot open {args.port}: {exc}", file=sys.stderr)
        return EXIT_LOCAL
    with port:
        for i, (what, msg) in enumerate(messages):
            port.write(msg.serialize())
            port.flush()
            answer = _wait_ack(port, args.timeout)
            if answer is False:
                print(f"mowerctl: the receiver refused (ACK-NAK) {what}: {msg}; is it a "
                      "ZED-F9P with HPG firmware 1.13 or newer?", file=sys.stderr)
                return EXIT_NAK
            if answer is None:
                last_baud = i == len(messages) - 1 and what.endswith("baud rate") \
                    and args.output == "uart1"
                if last_baud:  # it may have switched before its ACK reached us
                    print(f"{what}: no ACK at {args.baud} baud (expected if the port "
                          f"switched); reopen it at {args.output_baud}")
                    continue
                print(f"mowerctl: no answer to {what} within {args.timeout:g} s on "
                      f"{args.port} at {args.baud} baud (wrong port or baud rate, or UBX "
                      "input off on that port?)", file=sys.stderr)
                return EXIT_NO_ANSWER
            print(f"{what}: ACK")
    return 0
