#!/usr/bin/env python3
"""Talk to `endotwin emulate` with the vendors' public clients.

* Dynamixel: ROBOTIS's own `dynamixel-sdk` (PyPI, `pip install dynamixel-sdk`), Protocol 2.0:
  ping, broadcast ping, read, write, sync read and sync write, as against a real XM430 bus.
* Hyperion: the vendor's `hyperion.py` is not on PyPI, so this script speaks its documented
  wire format with `struct` (request header 'BBHI', response header 'BBHI', peak data
  header 'HHIQII' + int16 counts + float64 peaks) on the command and streaming ports.

Usage: tools/vendor_clients.py [ENDOTWIN_BINARY] [SCENARIO]
(default: $CARGO_TARGET_DIR/release/endotwin, scenarios/task1.toml). Exits non-zero on a
failed check.
"""
import json
import os
import socket
import struct
import subprocess
import sys
import tempfile
import time

from dynamixel_sdk import (COMM_SUCCESS, GroupSyncRead, GroupSyncWrite, PacketHandler, PortHandler)

failures = []


def check(ok, what):
    print(("ok   " if ok else "FAIL ") + what)
    if not ok:
        failures.append(what)


def dynamixel(port, ids):
    ph = PortHandler(port)
    check(ph.openPort(), f"dynamixel-sdk opens {port}")
    ph.setBaudRate(57600)
    pk = PacketHandler(2.0)
    for i in ids:
        model, res, err = pk.ping(ph, i)
        check(res == COMM_SUCCESS and err == 0 and model == 1020, f"ping id {i}: model {model} ({pk.getTxRxResult(res)})")
    found, res = pk.broadcastPing(ph)
    check(res == COMM_SUCCESS and sorted(found) == sorted(ids), f"broadcast ping finds {sorted(found)}")
    for i in ids:
        res, err = pk.write1ByteTxRx(ph, i, 64, 0)  # torque off
        check(res == COMM_SUCCESS and err == 0, f"id {i}: torque off")
        res, err = pk.write1ByteTxRx(ph, i, 11, 1)  # operating mode: velocity
        check(res == COMM_SUCCESS and err == 0, f"id {i}: velocity mode")
        mode, res, err = pk.read1ByteTxRx(ph, i, 11)
        check(res == COMM_SUCCESS and mode == 1, f"id {i}: reads back operating mode {mode}")
        res, err = pk.write1ByteTxRx(ph, i, 64, 1)
        check(res == COMM_SUCCESS and err == 0, f"id {i}: torque on")
    # EEPROM is locked while torque is on (access error 7), as on a real servo.
    res, err = pk.write1ByteTxRx(ph, ids[0], 11, 3)
    check(res == COMM_SUCCESS and err == 7, f"EEPROM write with torque on refused with access error (err {err})")
    p0, res, _ = pk.read4ByteTxRx(ph, ids[0], 132)
    check(res == COMM_SUCCESS, f"present position of id {ids[0]}: {p0} ticks")
    # Sync write a goal velocity (the emulated world starts moving), then sync read.
    sw = GroupSyncWrite(ph, pk, 104, 4)
    for i, v in zip(ids, [20, 0, 0]):
        sw.addParam(i, list(struct.pack('<i', v)))
    check(sw.txPacket() == COMM_SUCCESS, "sync write goal velocity [20, 0, 0]")
    time.sleep(1.0)
    sr = GroupSyncRead(ph, pk, 128, 8)
    for i in ids:
        sr.addParam(i)
    check(sr.txRxPacket() == COMM_SUCCESS, "sync read present velocity + position")
    vel = struct.unpack('<i', struct.pack('<I', sr.getData(ids[0], 128, 4)))[0]
    pos = struct.unpack('<i', struct.pack('<I', sr.getData(ids[0], 132, 4)))[0]
    check(abs(vel - 20) <= 2, f"id {ids[0]} present velocity {vel} units (goal 20)")
    check(pos - p0 > 10, f"id {ids[0]} moved {pos - p0} ticks in 1 s (20 units = 0.48 rad/s ~ 300 ticks/s at world rate)")
    sw.clearParam()
    for i in ids:
        sw.addParam(i, list(struct.pack('<i', 0)))
    check(sw.txPacket() == COMM_SUCCESS, "sync write goal velocity 0")
    for i in ids:
        pk.write1ByteTxRx(ph, i, 64, 0)
    ph.closePort()


def hyperion_request(sock, command, argument=""):
    sock.sendall(struct.pack('BBHI', 0, 0, len(command), len(argument)) + command.encode() + argument.encode())
    hdr = recv_exact(sock, 8)
    status, rtype, mlen, clen = struct.unpack('BBHI', hdr)
    message = recv_exact(sock, mlen).decode(errors='replace')
    content = recv_exact(sock, clen)
    return status, message, content


def recv_exact(sock, n):
    b = b''
    while len(b) < n:
        c = sock.recv(n - len(b))
        if not c:
            raise ConnectionError("closed")
        b += c
    return b


def parse_peaks(content):
    hl, version, _, serial, ts, tns = struct.unpack('HHIQII', content[:24])
    nch = (hl - 24) // 2
    counts = struct.unpack(f'{nch}h', content[24:hl])
    peaks = struct.unpack(f'{sum(counts)}d', content[hl:])
    return serial, counts, peaks


def hyperion(command_addr, stream_addr, n_cores, n_gratings):
    host, port = command_addr.rsplit(':', 1)
    with socket.create_connection((host, int(port)), timeout=5) as s:
        st, _, c = hyperion_request(s, '#GetSerialNumber')
        check(st == 0 and len(c) > 0, f"#GetSerialNumber: {c.decode(errors='replace')}")
        st, _, c = hyperion_request(s, '#isready')
        check(st == 0 and c[:1] == b'\x01', "#isready")
        st, _, c = hyperion_request(s, '#GetDutChannelCount')
        check(st == 0 and struct.unpack('I', c[:4])[0] == n_cores, f"#GetDutChannelCount = {struct.unpack('I', c[:4])[0]}")
        st, _, c = hyperion_request(s, '#GetPeaks')
        check(st == 0, "#GetPeaks")
        serial, counts, peaks = parse_peaks(c)
        check(list(counts) == [n_gratings] * n_cores and len(peaks) == n_cores * n_gratings, f"peaks: serial {serial}, counts {counts}")
        check(all(1400 < p < 2000 for p in peaks), f"peak wavelengths {min(peaks):.3f}..{max(peaks):.3f} nm")
        st, msg, _ = hyperion_request(s, '#NoSuchCommand')
        check(st != 0 and 'NoSuchCommand' in msg, f"unknown command refused: {msg}")
    host, port = stream_addr.rsplit(':', 1)
    with socket.create_connection((host, int(port)), timeout=5) as s:
        serials = []
        for _ in range(5):
            hdr = recv_exact(s, 8)
            st, _, mlen, clen = struct.unpack('BBHI', hdr)
            recv_exact(s, mlen)
            serial, counts, _ = parse_peaks(recv_exact(s, clen))
            serials.append(serial)
        check(serials == sorted(serials) and len(set(serials)) == 5, f"streaming port pushes new acquisitions: serials {serials}")


def main():
    binary = sys.argv[1] if len(sys.argv) > 1 else os.path.join(os.environ.get('CARGO_TARGET_DIR', 'target'), 'release', 'endotwin')
    scenario = sys.argv[2] if len(sys.argv) > 2 else 'scenarios/task1.toml'
    out = tempfile.mkdtemp(prefix='endotwin-vendor-')
    stop = os.path.join(out, 'STOP')
    emu = subprocess.Popen([binary, 'emulate', scenario, '--out', out, '--stop-file', stop, '--duration', '300'],
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        addr_file = os.path.join(out, 'addresses.json')
        t0 = time.time()
        while not os.path.exists(addr_file):
            if emu.poll() is not None or time.time() - t0 > 120:
                print(emu.stdout.read())
                sys.exit("the emulator did not start")
            time.sleep(0.1)
        a = json.load(open(addr_file))
        cal = json.load(open(a['fbg_calibration']))
        hyperion(a['hyperion_command'], a['hyperion_stream'], len(cal['cores']), len(cal['grating_s_m']))
        dynamixel(a['dynamixel_port'], a['dynamixel_ids'])
    finally:
        open(stop, 'w').close()
        try:
            emu.wait(timeout=30)
        except subprocess.TimeoutExpired:
            emu.kill()
    print(f"{len(failures)} failed" if failures else "all vendor-client checks passed")
    sys.exit(1 if failures else 0)


if __name__ == '__main__':
    main()
