"""Four CiA 402 drives in profile position mode as python-canopen LocalNodes on a socketcand bus.

The independent side of tests/canopen_drives.rs: the CANopen part (SDO server, NMT slave,
heartbeat producer started by writes to 0x1017, EMCY producer) is python-canopen's own; what
this program adds is the object dictionary and a minimal CiA 402 drive behind SDO read and
write callbacks: the state machine (controlword 0x6040 -> statusword 0x6041) and profile
position mode (set-point handshake, position actual following the target on a ramp).

The state machine keeps to python-canopen's reading of CiA 402 in canopen/profiles/p402.py:
the statusword patterns are State402.SW_MASK (the names printed are decoded from the
statusword with it), the controlword commands are State402.CW_*, and at start-up every
commanded transition of State402.TRANSITIONTABLE is replayed against this state machine
(check_against_p402): a mismatch ends the program before the bus is touched.

    python drives.py --host 127.0.0.1 --port PORT [--channel can0] [--nodes 1,2,3,4]
                     [--without-velocity 4] [--start-in-fault 3] [--trace]

One line per event on stdout (UNIX: wall clock, s):

    node N up                          booted (boot-up sent), PRE-OPERATIONAL
    ready                              every node is up
    state N UNIX NAME                  CiA 402 state change (NAME as p402's SW_MASK decodes it)
    write N 0xINDEX SUB 0xRAW UNIX     every SDO download the drive accepted (raw, little-endian)
    nmt N STATE                        NMT state change (python-canopen's NmtSlave)
    setpoint N TARGET IMMEDIATE        a new set-point taken (bit 4 rising edge), counts
    setpoint-refused N STATE mode=M    a bit 4 rising edge outside OPERATION ENABLED / mode 1
    fault-reset N                      fault reset (bit 7 rising edge) in FAULT
    sdo-abort N 0xINDEX SUB 0xCODE     python-canopen's SDO server aborted a transfer
    consumer-timeout N NODE GAP_MS     heartbeat consumer 0x1016: the watched node was silent
    heartbeats NODE COUNT MEAN_MS MIN_MS MAX_MS BAD   answer to count-heartbeats
    error TEXT                         something this program did not expect

Commands on stdin, one a line: `count-heartbeats SECONDS` (count the heartbeats of the node the
drives' 0x1016 entries name, over SECONDS from now), `fault N CODE` (drive N faults with EMCY
CODE), `quit`. End of input is `quit`.
"""

import argparse
import logging
import struct
import sys
import threading
import time

import can
import canopen
from canopen.objectdictionary import (
    INTEGER8,
    INTEGER16,
    INTEGER32,
    UNSIGNED8,
    UNSIGNED16,
    UNSIGNED32,
    ODArray,
    ODVariable,
    ObjectDictionary,
)
from canopen.profiles.p402 import State402
from canopen.sdo import SdoAbortedError

COUNTS_PER_TURN = 131072  # 2^17, the driver's default encoder resolution
DEVICE_TYPE_SERVO_402 = 0x00020192

# CiA 402 state names, spelt as p402's State402.SW_MASK spells them.
NRTSO = "NOT READY TO SWITCH ON"
SOD = "SWITCH ON DISABLED"
RTSO = "READY TO SWITCH ON"
SO = "SWITCHED ON"
OE = "OPERATION ENABLED"
QSA = "QUICK STOP ACTIVE"
FRA = "FAULT REACTION ACTIVE"
FAULT = "FAULT"

# Controlword commands (CiA 402 device control, p402's State402.CW_*): bits 7, 3, 2, 1, 0.
DISABLE_VOLTAGE = State402.CW_DISABLE_VOLTAGE  # 0xxx xx0x
QUICK_STOP = State402.CW_QUICK_STOP  # 0xxx x01x
SHUTDOWN = State402.CW_SHUTDOWN  # 0xxx x110
SWITCH_ON = State402.CW_SWITCH_ON  # 0xxx 0111 (also "disable operation")
ENABLE_OPERATION = State402.CW_OPERATION_ENABLED  # 0xxx 1111
FAULT_RESET_BIT = 0x80  # 0 -> 1 edge (p402's CW_SWITCH_ON_DISABLED, transition 15)

# Controlword bits of profile position mode.
NEW_SET_POINT = 0x0010  # bit 4
CHANGE_SET_IMMEDIATELY = 0x0020  # bit 5
RELATIVE = 0x0040  # bit 6
HALT = 0x0100  # bit 8

# Statusword bits besides the state pattern.
VOLTAGE_ENABLED = 0x0010  # bit 4
REMOTE = 0x0200  # bit 9: the controlword is processed
TARGET_REACHED = 0x0400  # bit 10
SET_POINT_ACKNOWLEDGE = 0x1000  # bit 12

# Transitions the drive makes on a command (CiA 402 state machine, numbered as in CiA 402 and
# in the comments of p402's TRANSITIONTABLE). A command not listed for a state changes nothing.
COMMANDED = {
    (SOD, SHUTDOWN): [RTSO],  # 2
    (RTSO, SWITCH_ON): [SO],  # 3
    (RTSO, ENABLE_OPERATION): [SO, OE],  # 3 + 4 ("switch on + enable operation")
    (RTSO, DISABLE_VOLTAGE): [SOD],  # 7
    (RTSO, QUICK_STOP): [SOD],  # 7
    (SO, ENABLE_OPERATION): [OE],  # 4
    (SO, SHUTDOWN): [RTSO],  # 6
    (SO, DISABLE_VOLTAGE): [SOD],  # 10
    (SO, QUICK_STOP): [SOD],  # 10
    (OE, SWITCH_ON): [SO],  # 5 (disable operation)
    (OE, SHUTDOWN): [RTSO],  # 8
    (OE, DISABLE_VOLTAGE): [SOD],  # 9
    (OE, QUICK_STOP): [QSA],  # 11
    # Quick stop option code as 5/6 (there is no 0x605A): stopped, the drive stays in QUICK
    # STOP ACTIVE until enable operation (16) or disable voltage (12).
    (QSA, ENABLE_OPERATION): [OE],  # 16
    (QSA, DISABLE_VOLTAGE): [SOD],  # 12
}

_print_lock = threading.Lock()


def emit(*parts):
    with _print_lock:
        sys.stdout.write(" ".join(str(p) for p in parts) + "\n")
        sys.stdout.flush()


def state_of(statusword):
    """The state a statusword shows, decoded as p402's BaseNode402.state does (SW_MASK)."""
    for name, (mask, value) in State402.SW_MASK.items():
        if statusword & mask == value:
            return name
    return None


def command_of(controlword):
    """The device control command a controlword gives (bit 7 clear), or None."""
    if controlword & 0x82 == 0x00:
        return DISABLE_VOLTAGE
    if controlword & 0x86 == 0x02:
        return QUICK_STOP
    if controlword & 0x87 == 0x06:
        return SHUTDOWN
    if controlword & 0x8F == 0x07:
        return SWITCH_ON
    if controlword & 0x8F == 0x0F:
        return ENABLE_OPERATION
    return None


def next_states(state, previous_cw, cw):
    """The states the drive goes through on controlword `cw` after `previous_cw`."""
    if cw & FAULT_RESET_BIT:
        # Fault reset on the rising edge (15); while bit 7 is held no other command counts.
        if state == FAULT and not previous_cw & FAULT_RESET_BIT:
            return [SOD]
        return []
    command = command_of(cw)
    return list(COMMANDED.get((state, command), []))


def check_against_p402():
    """Replays p402's TRANSITIONTABLE: every commanded transition must lead where it says."""
    automatic = ("START", NRTSO, FRA)  # transitions 0, 1, 14: no command
    wrong = []
    for (frm, to), cw in State402.TRANSITIONTABLE.items():
        if frm in automatic:
            continue
        went = next_states(frm, 0, cw)
        if not went or went[-1] != to:
            wrong.append(f"{frm} --0x{cw:02X}--> {went} (p402: {to})")
        # The statusword pattern of the target state must decode to it.
        if state_of(statusword_bits(to)) != to:
            wrong.append(f"statusword of {to} decodes to {state_of(statusword_bits(to))}")
    return wrong


def statusword_bits(state):
    """The statusword of `state`: p402's SW_MASK pattern, voltage enabled where powered."""
    _, value = State402.SW_MASK[state]
    if state in (RTSO, SO, OE, QSA):
        value |= VOLTAGE_ENABLED
    return value | REMOTE


def variable(index, name, data_type, access, default, subindex=0):
    var = ODVariable(name, index, subindex)
    var.data_type = data_type
    var.access_type = access
    var.default = default
    return var


def object_dictionary(has_velocity):
    """The objects the driver uses (CiA 301, CiA 402), with a drive's defaults."""
    od = ObjectDictionary()
    od.add_object(variable(0x1000, "Device type", UNSIGNED32, "ro", DEVICE_TYPE_SERVO_402))
    od.add_object(variable(0x1001, "Error register", UNSIGNED8, "ro", 0))
    consumer = ODArray("Consumer heartbeat time", 0x1016)
    consumer.add_member(variable(0x1016, "Highest sub-index supported", UNSIGNED8, "ro", 1, 0))
    consumer.add_member(variable(0x1016, "Consumer heartbeat time 1", UNSIGNED32, "rw", 0, 1))
    od.add_object(consumer)
    # 0: no heartbeat until the master configures one.
    od.add_object(variable(0x1017, "Producer heartbeat time", UNSIGNED16, "rw", 0))
    od.add_object(variable(0x603F, "Error code", UNSIGNED16, "ro", 0))
    od.add_object(variable(0x6040, "Controlword", UNSIGNED16, "rw", 0))
    od.add_object(variable(0x6041, "Statusword", UNSIGNED16, "ro", 0))
    od.add_object(variable(0x6060, "Modes of operation", INTEGER8, "rw", 0))
    od.add_object(variable(0x6061, "Modes of operation display", INTEGER8, "ro", 0))
    od.add_object(variable(0x6064, "Position actual value", INTEGER32, "ro", 0))
    if has_velocity:
        od.add_object(variable(0x606C, "Velocity actual value", INTEGER32, "ro", 0))
    od.add_object(variable(0x6075, "Motor rated current", UNSIGNED32, "rw", 10000))
    od.add_object(variable(0x6078, "Current actual value", INTEGER16, "ro", 0))
    od.add_object(variable(0x607A, "Target position", INTEGER32, "rw", 0))
    # 10 motor turns/s and 100 turns/s^2, in counts.
    od.add_object(variable(0x6081, "Profile velocity", UNSIGNED32, "rw", 10 * COUNTS_PER_TURN))
    od.add_object(
        variable(0x6083, "Profile acceleration", UNSIGNED32, "rw", 100 * COUNTS_PER_TURN)
    )
    return od


class Drive:
    """One drive: the CiA 402 behaviour behind a LocalNode's SDO callbacks."""

    def __init__(self, node, in_fault):
        self.node = node
        self.id = node.id
        self.lock = threading.RLock()
        self.state = NRTSO
        self.controlword = 0
        self.mode = 0
        self.position = 0.0  # counts
        self.move = None  # (start position, start time, target, velocity counts/s)
        self.pending = None  # a buffered set-point (bit 5 clear, a move running)
        self.setpoint_high = False  # bit 4 high since a set-point was taken
        self.error_code = 0
        self.error_register = 0
        self.consumer = None  # (node, time ms) from 0x1016 sub 1
        self.consumer_armed = False
        self.consumer_last = None
        self.consumer_reported = False
        node.add_read_callback(self.on_read)
        node.add_write_callback(self.on_write)
        # Transition 1: initialised, the drive goes to SWITCH ON DISABLED by itself; or, told
        # to start in FAULT, as if a fault had been found during initialisation (14).
        if in_fault:
            self.error_code = 0x2310  # continuous overcurrent
            self.error_register = 0x03  # generic, current
            self.go(FRA)
            self.go(FAULT)
        else:
            self.go(SOD)

    # -- state --------------------------------------------------------------------------

    def go(self, state):
        if state == self.state:
            return
        self.state = state
        shown = state_of(self.statusword())
        if shown != state:
            emit("error", f"node {self.id}: statusword 0x{self.statusword():04x} shows {shown}")
        if state != OE:
            # Motion ends where it is; no set-point is pending outside OPERATION ENABLED.
            self.stop_motion(time.monotonic())
        emit("state", self.id, f"{time.time():.6f}", state)

    def statusword(self):
        word = statusword_bits(self.state)
        if self.state in (OE, QSA) and self.move is None and self.pending is None:
            word |= TARGET_REACHED
        if self.setpoint_high or self.pending is not None:
            word |= SET_POINT_ACKNOWLEDGE
        return word

    def fault(self, code):
        """A fault: EMCY, FAULT REACTION ACTIVE, then FAULT (14) once the motor is stopped."""
        with self.lock:
            self.error_code = code
            self.error_register = 0x01
            self.node.emcy.send(code, self.error_register)
            self.go(FRA)
            self.go(FAULT)

    # -- profile position -----------------------------------------------------------------

    def advance(self, now):
        """Moves the position along the running move (a ramp at the profile velocity)."""
        if self.move is None:
            return
        start, t0, target, velocity = self.move
        travelled = velocity * (now - t0)
        if travelled >= abs(target - start):
            self.position = float(target)
            self.move = None
            if self.pending is not None:
                target, self.pending = self.pending, None
                self.start_move(target, now)
        else:
            self.position = start + (travelled if target > start else -travelled)

    def start_move(self, target, now):
        velocity = max(1, self.u32(0x6081))
        self.move = (self.position, now, target, velocity)

    def stop_motion(self, now):
        self.advance(now)
        self.move = None
        self.pending = None
        self.setpoint_high = False

    def velocity(self):
        if self.move is None:
            return 0
        start, _, target, velocity = self.move
        return velocity if target > start else -velocity

    def new_setpoint(self, cw, now):
        """Bit 4 rising edge in OPERATION ENABLED: take 0x607A, acknowledge with bit 12."""
        if self.state != OE or self.mode != 1 or self.pending is not None:
            emit("setpoint-refused", self.id, self.state, f"mode={self.mode}")
            return
        target = self.i32(0x607A)
        if cw & RELATIVE:
            target += round(self.position if self.move is None else self.move[2])
        immediate = bool(cw & CHANGE_SET_IMMEDIATELY)
        self.setpoint_high = True
        if immediate or self.move is None:
            self.advance(now)
            self.start_move(target, now)
        else:
            self.pending = target
        emit("setpoint", self.id, target, int(immediate))

    # -- object access --------------------------------------------------------------------

    def stored(self, index, subindex=0):
        try:
            return self.node.data_store[index][subindex]
        except KeyError:
            obj = self.node.object_dictionary[index]
            return obj.encode_raw(obj.default)

    def u32(self, index):
        return struct.unpack("<L", self.stored(index))[0]

    def i32(self, index):
        return struct.unpack("<l", self.stored(index))[0]

    def on_read(self, index, subindex, od, **_):
        with self.lock:
            now = time.monotonic()
            self.advance(now)
            if index == 0x6041:
                return self.statusword()
            if index == 0x6064:
                return int(round(self.position))
            if index == 0x606C:
                return self.velocity()
            if index == 0x6078:
                return 0
            if index == 0x6061:
                return self.mode
            if index == 0x603F:
                return self.error_code
            if index == 0x1001:
                return self.error_register
        return None

    def on_write(self, index, subindex, od, data, **_):
        """Called by LocalNode.set_data before it stores the value; raising aborts the SDO."""
        with self.lock:
            now = time.monotonic()
            self.advance(now)
            value = od.decode_raw(data)
            if index == 0x6060 and value not in (0, 1):
                # Only profile position (and no mode) here.
                raise SdoAbortedError(0x06090030)
            if index == 0x1016 and subindex == 1 and value >> 24:
                raise SdoAbortedError(0x06090030)
            emit(
                "write",
                self.id,
                f"0x{index:04x}",
                subindex,
                f"0x{int.from_bytes(bytes(data), 'little'):0{2 * len(data)}x}",
                f"{time.time():.6f}",
            )
            if index == 0x6060:
                self.mode = value
                if value != 1:
                    self.stop_motion(now)
            elif index == 0x6040:
                self.on_controlword(value, now)
            elif index == 0x1016 and subindex == 1:
                node, ms = (value >> 16) & 0xFF, value & 0xFFFF
                # CiA 301: the consumer starts with the first heartbeat after the entry.
                self.consumer = (node, ms) if node and ms else None
                self.consumer_armed = False
                self.consumer_reported = False

    def on_controlword(self, cw, now):
        previous, self.controlword = self.controlword, cw
        was = self.state
        for state in next_states(self.state, previous, cw):
            self.go(state)
        if was == FAULT and self.state == SOD:
            self.error_code = 0
            self.error_register = 0
            self.node.emcy.reset()
            emit("fault-reset", self.id)
        if self.state != OE:
            return
        if cw & NEW_SET_POINT and not previous & NEW_SET_POINT:
            self.new_setpoint(cw, now)
        elif not cw & NEW_SET_POINT:
            # Bit 4 low again: the set-point buffer is free unless a set-point waits in it.
            self.setpoint_high = False
        if cw & HALT:
            self.stop_motion(now)

    # -- heartbeat consumer ---------------------------------------------------------------

    def on_heartbeat(self, node):
        with self.lock:
            if self.consumer and self.consumer[0] == node:
                self.consumer_armed = True
                self.consumer_last = time.monotonic()
                self.consumer_reported = False

    def check_consumer(self, now):
        """Reported, not acted on: a drive that faulted on a scheduler hiccup of a loaded test
        machine would make the test flaky; the test checks the host heartbeat's period."""
        with self.lock:
            if not (self.consumer and self.consumer_armed) or self.consumer_reported:
                return
            gap = now - self.consumer_last
            if gap * 1000 > self.consumer[1]:
                self.consumer_reported = True
                emit("consumer-timeout", self.id, self.consumer[0], f"{gap * 1000:.1f}")


class HeartbeatLog:
    """Heartbeats of other nodes (the host's), with the frame timestamps socketcand gives."""

    def __init__(self):
        self.lock = threading.Lock()
        self.frames = []  # (node, timestamp, monotonic, data)

    def on_frame(self, can_id, data, timestamp):
        with self.lock:
            self.frames.append((can_id - 0x700, timestamp, time.monotonic(), bytes(data)))

    def count(self, nodes, seconds):
        start = time.monotonic()
        time.sleep(seconds)
        with self.lock:
            window = [f for f in self.frames if f[0] in nodes and f[2] >= start]
        if not nodes:
            emit("heartbeats", "none", 0, 0, 0, 0, 0)
            return
        times = [f[1] for f in window]
        gaps = [(b - a) * 1000 for a, b in zip(times, times[1:])]
        bad = sum(1 for f in window if f[3] != b"\x05")
        mean = sum(gaps) / len(gaps) if gaps else 0.0
        emit(
            "heartbeats",
            ",".join(str(n) for n in sorted(nodes)),
            len(window),
            f"{mean:.2f}",
            f"{min(gaps, default=0):.2f}",
            f"{max(gaps, default=0):.2f}",
            bad,
        )


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, required=True)
    parser.add_argument("--channel", default="can0")
    parser.add_argument("--nodes", default="1,2,3,4")
    parser.add_argument("--without-velocity", default="", help="nodes without 0x606C")
    parser.add_argument("--start-in-fault", default="", help="nodes that start in FAULT")
    parser.add_argument("--trace", action="store_true", help="every frame on stderr")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    # python-can's socketcand interface warns of every TCP read that ends inside an element.
    logging.getLogger("can").setLevel(logging.ERROR)
    ids = lambda text: [int(x) for x in text.split(",") if x.strip()]  # noqa: E731

    wrong = check_against_p402()
    if wrong:
        for w in wrong:
            emit("error", "state machine disagrees with p402:", w)
        return 2

    # The bus first, while it is quiet: python-can's socketcand handshake expects `< ok >`
    # alone in one read.
    bus = can.Bus(
        interface="socketcand",
        host=args.host,
        port=args.port,
        channel=args.channel,
        tcp_tune=True,
    )
    network = canopen.Network(bus)
    network.connect()
    if args.trace:

        class Trace(can.Listener):
            def on_message_received(self, msg):
                sys.stderr.write(f"rx {msg.arbitration_id:03X} {msg.data.hex()}\n")

        network.notifier.add_listener(Trace())

    drives = {}
    for nid in ids(args.nodes):
        node = canopen.LocalNode(nid, object_dictionary(nid not in ids(args.without_velocity)))
        network.add_node(node)
        drives[nid] = Drive(node, nid in ids(args.start_in_fault))
        original_abort = node.sdo.abort

        def abort(code=0x08000000, nid=nid, sdo=node.sdo, original=original_abort):
            index, subindex = sdo._index or 0, sdo._subindex or 0
            emit("sdo-abort", nid, f"0x{index:04x}", subindex, f"0x{code:08x}")
            original(code)

        node.sdo.abort = abort

    nmt_states = {nid: None for nid in drives}

    def on_nmt(can_id, data, timestamp):
        # After each LocalNode's own NmtSlave.on_command (subscribed first).
        for nid, drive in drives.items():
            state = drive.node.nmt.state
            if state != nmt_states[nid]:
                nmt_states[nid] = state
                emit("nmt", nid, state)

    network.subscribe(0, on_nmt)
    log = HeartbeatLog()

    def on_heartbeat(can_id, data, timestamp):
        log.on_frame(can_id, data, timestamp)
        for drive in drives.values():
            drive.on_heartbeat(can_id - 0x700)

    for other in range(1, 128):
        if other not in drives:
            network.subscribe(0x700 + other, on_heartbeat)

    for nid, drive in drives.items():
        # Power-on: INITIALISING sends the boot-up message, PRE-OPERATIONAL starts the
        # heartbeat producer with 0x1017 (0 here: none until the master writes it).
        drive.node.nmt.state = "INITIALISING"
        drive.node.nmt.state = "PRE-OPERATIONAL"
        nmt_states[nid] = drive.node.nmt.state
        emit("node", nid, "up")

    stop = threading.Event()

    def supervise():
        while not stop.wait(0.005):
            now = time.monotonic()
            for drive in drives.values():
                drive.check_consumer(now)
            try:
                network.check()
            except Exception as e:  # noqa: BLE001
                emit("error", f"receiving stopped: {e!r}")
                return

    threading.Thread(target=supervise, daemon=True).start()
    emit("ready")

    while True:
        line = sys.stdin.readline()
        if not line:
            break
        words = line.split()
        if not words:
            continue
        if words[0] == "quit":
            break
        if words[0] == "count-heartbeats" and len(words) == 2:
            watched = {d.consumer[0] for d in drives.values() if d.consumer}
            seconds = float(words[1])
            threading.Thread(target=log.count, args=(watched, seconds), daemon=True).start()
        elif words[0] == "fault" and len(words) == 3 and int(words[1]) in drives:
            drives[int(words[1])].fault(int(words[2], 0))
        else:
            emit("error", f"unknown command {line.strip()!r}")
    stop.set()
    network.disconnect()
    return 0


if __name__ == "__main__":
    sys.exit(main())
