"""bench/wsclient.py, the load generator's WebSocket client: its frames against the
`websockets` package's own parser (masked, every length encoding), server frames split
across reads, ping, close, and a refused handshake."""

from __future__ import annotations

import asyncio
import base64
import hashlib

import pytest
from websockets.frames import Frame, Opcode
from websockets.streams import StreamReader

from bench.wsclient import OP_BINARY, OP_TEXT, WsClient, WsError, encode_frame

GUID = b"258EAFA5-E914-47DA-95CA-C5AB0DC85B11"


def parse_client_frame(data: bytes) -> Frame:
    """A frame as a server reads it (the websockets package's parser, mask=True)."""
    reader = StreamReader()
    reader.feed_data(data)
    parser = Frame.parse(reader.read_exact, mask=True, max_size=None)
    try:
        next(parser)
    except StopIteration as done:
        return done.value
    raise AssertionError("incomplete frame")


def server_frame(opcode: int, payload: bytes) -> bytes:
    n = len(payload)
    if n < 126:
        head = bytes((0x80 | opcode, n))
    elif n < 65536:
        head = bytes((0x80 | opcode, 126)) + n.to_bytes(2, "big")
    else:
        head = bytes((0x80 | opcode, 127)) + n.to_bytes(8, "big")
    return head + payload


@pytest.mark.parametrize("n", [0, 1, 125, 126, 65535, 65536, 70000])
def test_client_frames_parse_as_masked_frames(n):
    payload = bytes(range(256)) * (n // 256) + bytes(range(n % 256))
    frame = parse_client_frame(encode_frame(OP_BINARY, payload, b"\x9a\x0b\xfe\x33"))
    assert frame.opcode == Opcode.BINARY and frame.fin
    assert frame.data == payload


class FakeTransport(asyncio.Transport):
    def __init__(self) -> None:
        super().__init__()
        self.written: list[bytes] = []
        self.closed = False

    def write(self, data) -> None:
        self.written.append(bytes(data))

    def is_closing(self) -> bool:
        return self.closed

    def close(self) -> None:
        self.closed = True


def opened_client(status: str = "101 Switching Protocols") -> tuple[WsClient, FakeTransport]:
    client = WsClient("127.0.0.1:1", "/x", {"Authorization": "Bearer t"}, max_size=1 << 20)
    transport = FakeTransport()
    client.connection_made(transport)
    request = transport.written.pop(0).decode()
    assert request.startswith("GET /x HTTP/1.1\r\n") and "Authorization: Bearer t" in request
    key = request.split("Sec-WebSocket-Key: ")[1].split("\r\n")[0]
    accept = base64.b64encode(hashlib.sha1(key.encode() + GUID).digest()).decode()
    client.data_received(
        f"HTTP/1.1 {status}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
        f"Sec-WebSocket-Accept: {accept}\r\n\r\n".encode()
    )
    return client, transport


def test_messages_split_across_reads_arrive_whole_and_in_order():
    async def go():
        client, transport = opened_client()
        assert client.handshake.done() and client.handshake.exception() is None
        got: list = []
        client.on_message = got.append
        stream = (
            server_frame(OP_TEXT, b'{"type":"ready"}')
            + server_frame(OP_BINARY, b"\x01" * 300)
            + server_frame(0x9, b"hi")  # ping
            + server_frame(OP_BINARY, b"\x02" * 70000)
        )
        for i in range(0, len(stream), 7):  # seven bytes at a time
            client.data_received(stream[i : i + 7])
        assert got == ['{"type":"ready"}', b"\x01" * 300, b"\x02" * 70000]
        pong = parse_client_frame(transport.written[-1])
        assert pong.opcode == Opcode.PONG and pong.data == b"hi"
        # the close handshake: answered, then `closed` holds the server's code
        client.data_received(server_frame(0x8, (1000).to_bytes(2, "big")))
        assert parse_client_frame(transport.written[-1]).opcode == Opcode.CLOSE
        assert client.closed.result() == 1000 and transport.closed
        with pytest.raises(WsError):
            client.send(b"late")

    asyncio.run(go())


def test_recv_queues_until_a_callback_is_set():
    async def go():
        client, _ = opened_client()
        client.data_received(server_frame(OP_TEXT, b"first") + server_frame(OP_TEXT, b"second"))
        assert await client.recv() == "first"
        assert await client.recv() == "second"

    asyncio.run(go())


def test_refused_handshake_and_protocol_errors():
    async def go():
        client, transport = opened_client("403 Forbidden")
        with pytest.raises(WsError, match="403"):
            client.handshake.result()
        assert transport.closed
        client, transport = opened_client()
        client.data_received(bytes((0x82, 0x80 | 1)) + b"mask" + b"x")  # a masked frame
        assert client.closed.result() == 1002 and transport.closed
        client, _ = opened_client()
        client.data_received(bytes((0x02, 1)) + b"x")  # a fragment (FIN unset)
        assert client.closed.result() == 1002

    asyncio.run(go())


def test_a_dropped_connection_closes_quietly():
    async def go():
        client, transport = opened_client()
        transport.closed = True
        client.connection_lost(ConnectionResetError())
        assert client.closed.result() == 1006
        client.close()  # nothing to send to: no error
        with pytest.raises(WsError):
            await client.recv()
        client, _ = opened_client()
        client.data_received(server_frame(OP_TEXT, b"\xff\xfe"))  # not UTF-8
        assert client.closed.result() == 1002

    asyncio.run(go())
