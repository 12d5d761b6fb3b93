"""The exo_udp python-can interface: CAN over UDP on 127.0.0.1, real sockets and processes."""

from __future__ import annotations

import select
import socket
import subprocess
import sys
import textwrap

import can
import canopen
import pytest

from conftest import wait_for
from exo_drivers.eds import default_eds_path
from exo_drivers.udpcan import (
    MAX_BURST,
    UdpCanBus,
    decode_frame,
    decode_frames,
    encode_frame,
    parse_channel,
)


@pytest.fixture
def hub():
    bus = can.Bus(interface="exo_udp", channel="udp-hub://127.0.0.1:0")
    yield bus
    bus.shutdown()


def channel_of(hub: can.BusABC) -> str:
    return f"udp://127.0.0.1:{hub.address[1]}"


def client(hub: can.BusABC) -> can.BusABC:
    bus = can.Bus(interface="exo_udp", channel=channel_of(hub))

    def registered() -> bool:
        hub.recv(0.01)  # the hub registers clients as it reads
        return bus.address in hub.clients

    wait_for(registered, what="the client's registration")
    return bus


def test_the_entry_point_gives_the_interface(hub):
    assert isinstance(hub, UdpCanBus) and hub.is_hub


def test_frames_cross_processes(hub):
    # The child echoes every frame with arbitration id + 1 until it gets id 0x7FF.
    child = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import can
        bus = can.Bus(interface="exo_udp", channel={channel_of(hub)!r})
        bus.send(can.Message(arbitration_id=0x001, data=b"hi", is_extended_id=False))
        while True:
            m = bus.recv(10)
            if m is None or m.arbitration_id == 0x7FF:
                break
            bus.send(can.Message(arbitration_id=m.arbitration_id + 1, data=m.data, dlc=m.dlc,
                                 is_extended_id=m.is_extended_id, is_remote_frame=m.is_remote_frame,
                                 is_error_frame=m.is_error_frame))
        bus.shutdown()
        """)])
    try:
        hello = hub.recv(20)
        assert hello is not None and hello.arbitration_id == 0x001 and bytes(hello.data) == b"hi"
        frames = [can.Message(arbitration_id=0x180, data=bytes(range(8)), is_extended_id=False),
                  can.Message(arbitration_id=0x080, data=b"", is_extended_id=False),
                  can.Message(arbitration_id=0x1ABCDE0, data=b"\x01\x02", is_extended_id=True),
                  can.Message(arbitration_id=0x600, dlc=8, is_remote_frame=True,
                              is_extended_id=False)]
        for sent in frames:
            hub.send(sent)
            back = hub.recv(10)
            assert back is not None
            assert back.arbitration_id == sent.arbitration_id + 1
            assert back.is_extended_id == sent.is_extended_id
            assert back.is_remote_frame == sent.is_remote_frame
            assert back.dlc == sent.dlc
            if not sent.is_remote_frame:
                assert bytes(back.data) == bytes(sent.data)
        hub.send(can.Message(arbitration_id=0x7FF, is_extended_id=False))
        assert child.wait(timeout=20) == 0
    finally:
        child.kill()
        child.wait(timeout=10)


def test_the_hub_forwards_between_clients_and_never_echoes(hub):
    a, b = client(hub), client(hub)
    try:
        wait_for(lambda: {a.address, b.address} <= set(hub.clients), what="both clients")
        a.send(can.Message(arbitration_id=0x201, data=b"\x0f\x00\x10\x00", is_extended_id=False))
        at_hub = hub.recv(5)  # the hub reads, so it forwards
        at_b = b.recv(5)
        assert at_hub is not None and at_hub.arbitration_id == 0x201
        assert at_b is not None and bytes(at_b.data) == b"\x0f\x00\x10\x00"
        assert a.recv(0.2) is None  # not to the sender
        hub.send(can.Message(arbitration_id=0x080, data=b"", is_extended_id=False))
        assert a.recv(5).arbitration_id == 0x080 and b.recv(5).arbitration_id == 0x080
        assert hub.recv(0.2) is None
    finally:
        a.shutdown()
        b.shutdown()
    wait_for(lambda: hub.recv(0.01) is None and not hub.clients, what="the clients' goodbye")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="SO_TIMESTAMPNS is Linux's")
def test_a_frame_is_stamped_when_it_arrived_not_when_it_was_read(hub):
    import time

    a = client(hub)
    try:
        sent = time.time()
        hub.send(can.Message(arbitration_id=0x181, data=b"\x27\x06", is_extended_id=False))
        time.sleep(0.3)  # a reader busy elsewhere
        read_from = time.time()
        msg = a.recv(5)
        assert msg is not None and msg.arbitration_id == 0x181
        # The kernel's arrival stamp: after the send, long before the read.
        assert sent - 0.01 <= msg.timestamp < read_from - 0.2, (sent, msg.timestamp, read_from)
    finally:
        a.shutdown()


def test_receive_own_messages_echoes_locally(hub):
    own = can.Bus(interface="exo_udp", channel=channel_of(hub), receive_own_messages=True)
    try:
        own.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
        echo = own.recv(1)
        assert echo is not None and echo.arbitration_id == 0x123 and not echo.is_rx
    finally:
        own.shutdown()


def test_canopen_sdo_over_it(hub):
    server_net, client_net = canopen.Network(), canopen.Network()
    server_net.connect(interface="exo_udp", channel="udp-hub://127.0.0.1:0")
    port = server_net.bus.address[1]
    client_net.connect(interface="exo_udp", channel=f"udp://127.0.0.1:{port}", bitrate=1_000_000)
    try:
        local = canopen.LocalNode(5, str(default_eds_path()))
        server_net.add_node(local)
        remote = canopen.RemoteNode(5, str(default_eds_path()))
        client_net.add_node(remote)
        remote.sdo.RESPONSE_TIMEOUT = 2.0
        remote.sdo[0x1017].raw = 50  # producer heartbeat time [ms]: a download ...
        assert remote.sdo[0x1017].raw == 50  # ... and an upload
        assert int.from_bytes(local.get_data(0x1017, 0), "little") == 50
    finally:
        client_net.disconnect()
        server_net.disconnect()


@pytest.mark.parametrize("channel", [
    "udp://10.0.0.1:5000",  # not loopback
    "udp://192.168.1.10:5000",
    "udp://[::1]:5000",  # IPv6
    "udp://example.com:5000",
    "tcp://127.0.0.1:5000",  # scheme
    "udp://127.0.0.1",  # no port
    "udp://127.0.0.1:0",  # a client needs the hub's port
    "udp://127.0.0.1:99999",
    "udp://127.0.0.1:5000/path",
    "",
    None,
])
def test_bad_channels_are_refused(channel):
    with pytest.raises(can.CanInitializationError):
        can.Bus(interface="exo_udp", channel=channel)


def test_a_taken_hub_port_is_refused(hub):
    with pytest.raises(can.CanInitializationError, match="cannot bind"):
        can.Bus(interface="exo_udp", channel=f"udp-hub://127.0.0.1:{hub.address[1]}")
    # server=True makes a hub of a udp:// channel, and finds the port taken too.
    with pytest.raises(can.CanInitializationError, match="cannot bind"):
        can.Bus(interface="exo_udp", channel=channel_of(hub), server=True)


def test_channel_forms():
    assert parse_channel("udp://127.0.0.1:5000") == ("127.0.0.1", 5000, False)
    assert parse_channel("udp-hub://127.0.0.1:5000") == ("127.0.0.1", 5000, True)
    assert parse_channel("localhost:5000", server=True) == ("127.0.0.1", 5000, True)


@pytest.fixture
def raw():
    """A plain UDP socket on loopback: datagrams exo_udp did not make."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    yield sock
    sock.close()


#: A well-formed datagram: drive 1's TPDO1.
GOOD = encode_frame(can.Message(arbitration_id=0x181, data=b"\x27\x00", is_extended_id=False))


def test_a_malformed_datagram_is_dropped_and_counted(hub, raw):
    bad = [b"", b"\x00garbage", GOOD[:-1],  # short
           GOOD + b"\x00",  # long
           b"\xe5\x00\x00\x00\x01\x81\x09" + bytes(9),  # dlc 9
           b"\xe5\x00\x00\x00\x08\x00\x00",  # 11-bit id 0x800
           b"\xe5\x80\x00\x00\x01\x81\x00",  # unknown flag
           b"\xe6\x99"]  # a registration of another version
    for datagram in bad:
        raw.sendto(datagram, hub.address)
    raw.sendto(GOOD, hub.address)
    msg = hub.recv(5)
    assert msg is not None and msg.arbitration_id == 0x181
    assert hub.malformed == len(bad)


def test_a_burst_arrives_as_its_frames_in_order_and_is_forwarded_whole(hub):
    a, b = client(hub), client(hub)
    try:
        wait_for(lambda: {a.address, b.address} <= set(hub.clients), what="both clients")
        burst = [can.Message(arbitration_id=0x080, data=b"", is_extended_id=False)] + [
            can.Message(arbitration_id=0x180 + n, data=bytes([n, 0x27, 0x06]),
                        is_extended_id=False) for n in range(1, 4)]
        hub.send_burst(burst)
        got = [a.recv(5) for _ in burst]
        assert [(m.arbitration_id, bytes(m.data)) for m in got] == \
            [(m.arbitration_id, bytes(m.data)) for m in burst]
        assert len({m.timestamp for m in got}) == 1  # one datagram, one arrival stamp
        assert a.recv(0.1) is None
        # A client's burst: the hub reads every frame of it and forwards it to the other.
        a.send_burst(burst[1:])
        assert [hub.recv(5).arbitration_id for _ in burst[1:]] == [0x181, 0x182, 0x183]
        assert [b.recv(5).arbitration_id for _ in range(4)] == [0x080, 0x181, 0x182, 0x183]
        assert [b.recv(5).arbitration_id for _ in burst[1:]] == [0x181, 0x182, 0x183]
        # More than MAX_BURST frames go as several datagrams, still in order.
        many = [can.Message(arbitration_id=0x100 + k, data=bytes([k]), is_extended_id=False)
                for k in range(MAX_BURST + 5)]
        hub.send_burst(many)
        assert [a.recv(5).arbitration_id for _ in many] == [m.arbitration_id for m in many]
    finally:
        a.shutdown()
        b.shutdown()


def test_a_burst_with_one_bad_frame_is_dropped_whole(hub, raw):
    raw.sendto(GOOD + b"\xe5\x00\x00\x00\x01\x82\x09" + bytes(9), hub.address)  # dlc 9
    raw.sendto(GOOD * (MAX_BURST + 1), hub.address)  # longer than a burst may be
    raw.sendto(GOOD + GOOD, hub.address)
    assert [hub.recv(5).arbitration_id for _ in range(2)] == [0x181, 0x181]
    assert hub.recv(0.1) is None
    assert hub.malformed == 2
    assert decode_frame(GOOD + GOOD) is None  # not one frame
    assert len(decode_frames(GOOD + GOOD)) == 2


def test_a_client_drops_frames_from_anyone_but_its_hub(hub):
    bus = client(hub)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        raw.sendto(encode_frame(can.Message(arbitration_id=0x080, is_extended_id=False)),
                   bus.address)
        assert bus.recv(0.3) is None
        assert bus.foreign == 1
    finally:
        raw.close()
        bus.shutdown()


def test_frames_it_cannot_carry_are_refused(hub):
    with pytest.raises(can.CanOperationError):
        hub.send(can.Message(arbitration_id=0x800, is_extended_id=False, check=False))
    with pytest.raises(can.CanOperationError):
        hub.send(can.Message(arbitration_id=0x100, is_fd=True, data=bytes(12),
                             is_extended_id=False))
    msg = can.Message(arbitration_id=0x1FFFFFFF, data=b"\xff" * 8, is_extended_id=True,
                      is_error_frame=True)
    back = decode_frame(encode_frame(msg))
    assert back is not None and back.equals(msg, timestamp_delta=None, check_channel=False)


def test_send_after_shutdown_raises():
    bus = can.Bus(interface="exo_udp", channel="udp-hub://127.0.0.1:0")
    bus.shutdown()
    with pytest.raises(can.CanOperationError):
        bus.send(can.Message(arbitration_id=0x080, is_extended_id=False))


def test_canopen_io_drain_takes_raw_frames_as_python_can_would(hub):
    """canopen_io.drain's path without python-can objects (UdpCanBus.recv_frames): a
    subscriber gets every standard frame with the same id, data and arrival stamp as
    through python-can's recv (the same bus read with a match-all software filter,
    which takes that path); any other frame, or one nobody subscribed to, reaches the
    network's listener as a message. A burst's rest left by recv() comes first."""
    from exo_drivers import canopen_io

    sender = client(hub)
    burst = [can.Message(arbitration_id=0x080, data=b"", is_extended_id=False),
             can.Message(arbitration_id=0x181, data=bytes([1, 2, 3]), is_extended_id=False),
             can.Message(arbitration_id=0x1ABCDE, data=bytes([9]), is_extended_id=True),
             can.Message(arbitration_id=0x182, is_remote_frame=True, dlc=2,
                         is_extended_id=False),
             can.Message(arbitration_id=0x300, data=bytes([7]), is_extended_id=False)]

    class Listener(can.Listener):
        def __init__(self) -> None:
            self.got: list[can.Message] = []

        def on_message_received(self, msg: can.Message) -> None:
            self.got.append(msg)

    def read(filtered: bool) -> tuple[list, list]:
        net = canopen.Network(hub)
        net.listeners = [Listener()]
        calls: list = []
        for cob in (0x080, 0x181, 0x182):
            net.subscribe(cob, lambda i, d, t: calls.append((i, bytes(d), t)))
        hub.set_filters([{"can_id": 0, "can_mask": 0}] if filtered else None)
        sender.send_burst(burst)
        wait_for(lambda: bool(select.select([hub.fileno()], [], [], 0)[0]), what="the burst")
        assert canopen_io.drain(net) == len(burst)
        return calls, [(m.arbitration_id, m.is_extended_id, m.is_remote_frame, m.dlc,
                        bytes(m.data), m.channel) for m in net.listeners[0].got]

    try:
        raw_calls, raw_heard = read(False)
        can_calls, can_heard = read(True)
        assert [c[:2] for c in raw_calls] == [c[:2] for c in can_calls] == \
            [(0x080, b""), (0x181, bytes([1, 2, 3]))]
        assert raw_calls[0][2] == raw_calls[1][2] > 0  # one datagram, its arrival stamp
        assert raw_heard == can_heard == [
            (0x1ABCDE, True, False, 1, bytes([9]), hub.channel),
            (0x182, False, True, 2, b"", hub.channel),
            (0x300, False, False, 1, bytes([7]), hub.channel)]
        # recv() took the burst's first frame: its rest comes first through recv_frames.
        hub.set_filters(None)
        sender.send_burst(burst[:2])
        assert hub.recv(5).arbitration_id == 0x080
        frames, _ = hub.recv_frames()
        assert [(f[0], f[1], bytes(f[3])) for f in frames] == [(0, 0x181, bytes([1, 2, 3]))]
        assert hub.recv_frames() is None
    finally:
        sender.shutdown()
