"""POST /diagnose N times, back to back, over one keep-alive HTTP/1.1 connection.

usage: client.py PORT N BODY_FILE    (prints how many were answered 200)
"""
import socket
import sys

port, n, body_file = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
body = open(body_file, "rb").read()
request = (
    b"POST /diagnose HTTP/1.1\r\nHost: bench\r\nContent-Type: application/json\r\n"
    b"Content-Length: %d\r\n\r\n" % len(body)
) + body
sock = socket.create_connection(("127.0.0.1", port))
ok, buffered = 0, b""
for _ in range(n):
    sock.sendall(request)
    while True:
        end = buffered.find(b"\r\n\r\n")
        if end >= 0:
            head = buffered[:end].decode()
            length = next(
                int(line.split(":", 1)[1])
                for line in head.split("\r\n")
                if line.lower().startswith("content-length:")
            )
            if len(buffered) >= end + 4 + length:
                ok += head.startswith("HTTP/1.1 200")
                buffered = buffered[end + 4 + length :]
                break
        buffered += sock.recv(65536)
print("answered", ok)
