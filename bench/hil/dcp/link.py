"""The UDP link of the HIL loop (one socket, control and data PDUs) and its
seeded fault injector."""
import random
import select
import socket

from bench.hil.dcp.constants import PduType

__all__ = ["parse_hostport", "FaultInjector", "Link"]

def parse_hostport(text: str, default_host: str = "127.0.0.1") -> tuple:
    """(host, port) from HOST:PORT, :PORT or PORT.

    Parameters
    ----------
    text : str
        The address.
    default_host : str
        The host when ``text`` has none.
    """
    text = str(text).strip()
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = "", text
    host = host.strip("[]") or default_host
    try:
        port = int(port)
    except ValueError:
        raise ValueError(f"'{text}' is not HOST:PORT") from None
    if not 0 <= port <= 65535:
        raise ValueError(f"port {port} out of range")
    return host, port


class FaultInjector:
    """Seeded faults on the DAT_input_output datagrams a link sends.

    Per datagram, one of: dropped (probability ``drop``), sent twice
    (``duplicate``), held back and sent after the next one (``reorder``), or
    sent as is.  Independently, with probability ``garbage``, a malformed
    datagram is sent first: an unknown type id, a truncated DAT header, a DAT
    of a wrong length, or an empty datagram -- all invalid by construction.
    Counts what it did, and the sequence ids it dropped, so a receiver's
    counters can be checked against it.

    Parameters
    ----------
    drop, duplicate, reorder, garbage : float
        Probabilities per datagram (drop + duplicate + reorder <= 1).
    seed : int
        Seed of the decisions.
    """

    def __init__(self, drop=0.0, duplicate=0.0, reorder=0.0, garbage=0.0, seed=0):
        for name, p in (("drop", drop), ("duplicate", duplicate), ("reorder", reorder),
                        ("garbage", garbage)):
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"fault probability {name} = {p!r} outside [0, 1]")
        if drop + duplicate + reorder > 1.0:
            raise ValueError("drop + duplicate + reorder must not exceed 1")
        self.p = (float(drop), float(duplicate), float(reorder), float(garbage))
        self.rng = random.Random(seed)
        self.seed = seed
        self.counts = {"datagrams": 0, "dropped": 0, "duplicated": 0, "reordered": 0,
                       "garbage": 0}
        self.dropped_seqs = []
        self.events = []        # sequence ids in the order sent (None: a garbage datagram)
        self._held = None

    @property
    def active(self):
        return any(self.p)

    def _garbage(self):
        r = self.rng
        kind = r.randrange(4)
        if kind == 0:
            return bytes([r.choice([0x00, 0x50, 0x7F, 0xC0, 0xFF])]) + r.randbytes(r.randrange(0, 24))
        if kind == 1:
            return bytes([PduType.DAT_input_output]) + r.randbytes(r.randrange(0, 4))
        if kind == 2:  # header, then a payload that is no whole number of float64s
            return (bytes([PduType.DAT_input_output]) + r.randbytes(4)
                    + r.randbytes(8 * r.randrange(0, 6) + r.randrange(1, 8)))
        return b""

    def process(self, data, seq):
        """The datagrams to send (in order) for ``data`` with sequence id ``seq``."""
        out = []
        drop, dup, reorder, garbage = self.p
        r = self.rng
        ev = self.events
        self.counts["datagrams"] += 1
        if garbage and r.random() < garbage:
            out.append(self._garbage())
            ev.append(None)
            self.counts["garbage"] += 1
        x = r.random()
        if x < drop:
            self.counts["dropped"] += 1
            self.dropped_seqs.append(seq)
        elif x < drop + dup:
            self.counts["duplicated"] += 1
            out.extend((data, data))
            ev.extend((seq, seq))
        elif x < drop + dup + reorder and self._held is None:
            self.counts["reordered"] += 1
            self._held = (data, seq)
            return out
        else:
            out.append(data)
            ev.append(seq)
        if self._held is not None:
            out.append(self._held[0])
            ev.append(self._held[1])
            self._held = None
        return out

    def flush(self):
        """The datagram held back for reordering, if any (at the end of a run)."""
        if self._held is None:
            return []
        data, seq = self._held
        self._held = None
        self.events.append(seq)
        return [data]

    @property
    def delivered_seqs(self):
        return [e for e in self.events if e is not None]

    def expected(self, last_read=None):
        """What a receiver of the datagrams sent so far should have counted.

        ``last_read``: the receiver read the stream up to the first arrival
        of this sequence id and no further (a controller ending its run);
        None: it read everything.  Lost = dropped ids below the highest one
        read (a drop at the very end is not noticed); duplicates = second
        copies read; reordered = ids read after a newer one; malformed =
        garbage datagrams read.
        """
        ev = self.events
        if last_read is not None:
            try:
                ev = ev[:ev.index(last_read) + 1]
            except ValueError:
                pass
        seen, top = set(), -1
        dups = reordered = garbage = 0
        for e in ev:
            if e is None:
                garbage += 1
            elif e in seen:
                dups += 1
            else:
                if e < top:
                    reordered += 1
                seen.add(e)
                top = max(top, e)
        lost = sum(1 for s in set(self.dropped_seqs) if s < top and s not in seen)
        return {"lost": lost, "duplicates": dups, "reordered": reordered, "malformed": garbage}


class Link:
    """One UDP port: control PDUs and data PDUs to/from one peer.

    :meth:`attach` gives one sender (a slave's registered master) a queue of
    its own in the kernel: a second socket on the same address, connected
    to that sender, so the kernel delivers its datagrams there and nowhere
    else, and everything from other senders into the first socket.  A
    flood from another address then fills only the first socket's buffer:
    it can be dropped, but it can never push the peer's datagrams out.
    :meth:`recv` reads the peer's queue first.  The port is bound without
    address reuse (a second process cannot bind it); reuse is switched on
    after the bind, for the peer socket only.

    Parameters
    ----------
    bind : tuple
        (host, port) to bind.
    peer : tuple or None
        Default destination.
    faults : FaultInjector or None
        Faults on the DAT PDUs sent.
    rcvbuf : int
        Receive buffer size, bytes.
    """

    def __init__(self, bind=("127.0.0.1", 0), peer=None, faults=None, rcvbuf=1 << 20):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.rcvbuf = rcvbuf
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        except OSError:
            pass
        self.sock.bind(bind)
        self.addr = self.sock.getsockname()
        self.peer = peer
        self.faults = faults
        self.send_errors = 0
        self.sent = 0
        self._timeout = None
        self.peer_sock = None
        self.attached = None

    def attach(self, addr):
        """Give ``addr`` its own kernel queue (see the class docstring); False
        where the system does not allow it (then everything comes through
        the one socket, as before)."""
        self.detach()
        ps = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            ps.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                ps.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self.rcvbuf)
            except OSError:
                pass
            ps.bind(self.addr)
            ps.connect(addr)
            ps.setblocking(False)
        except OSError:
            ps.close()
            return False
        finally:
            try:
                self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 0)
            except OSError:
                pass
        self.peer_sock, self.attached = ps, tuple(addr)
        self.sock.settimeout(0.0)
        self._timeout = 0.0
        # poll, not select: with select() on the two sockets the p99 receive latency on
        # loopback was 1.7-2.3 ms against 0.3 ms with poll (2-core machine, load 5)
        self._poll = select.poll()
        for sock in (ps, self.sock):
            self._poll.register(sock, select.POLLIN)
        self._peer_fd = ps.fileno()
        return True

    def detach(self):
        """Back to one socket (what is queued for the attached peer is dropped)."""
        if self.peer_sock is not None:
            self.peer_sock.close()
            self.peer_sock = self.attached = self._poll = None

    def send(self, data, addr=None):
        """Send a control PDU (never fault-injected)."""
        try:
            self.sock.sendto(data, addr or self.peer)
            self.sent += 1
            return True
        except OSError:
            self.send_errors += 1
            return False

    def send_data(self, data, seq, addr=None):
        """Send a DAT PDU through the fault injector, if any."""
        if self.faults is None:
            return self.send(data, addr)
        for d in self.faults.process(data, seq):
            self.send(d, addr)
        return True

    def flush(self, addr=None):
        """Send what the fault injector still holds."""
        if self.faults is not None:
            for d in self.faults.flush():
                self.send(d, addr)

    def recv(self, timeout):
        """(data, addr), or None after ``timeout`` s (0: poll); the attached
        peer's datagrams first."""
        ps = self.peer_sock
        if ps is not None:
            return self._recv_two(ps, timeout)
        if timeout <= 0:
            timeout = 0.0
        if timeout != self._timeout:
            self.sock.settimeout(timeout)
            self._timeout = timeout
        try:
            return self.sock.recvfrom(65536)
        except (TimeoutError, BlockingIOError):
            return None
        except OSError:  # ICMP port unreachable surfaces here on some systems
            return None

    def _recv_two(self, ps, timeout):
        """One poll of both sockets (the peer's first), then one read."""
        try:
            ready = self._poll.poll(timeout * 1e3 if timeout > 0 else 0)
        except (OSError, ValueError):
            return None
        if not ready:
            return None
        try:
            if any(fd == self._peer_fd for fd, _ in ready):
                return ps.recv(65536), self.attached
            return self.sock.recvfrom(65536)
        except OSError:  # nothing after all, or the peer's ICMP port unreachable
            return None

    def close(self):
        """Close the socket(s)."""
        self.detach()
        self.sock.close()
