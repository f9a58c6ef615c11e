"""Child process for the SIGKILL test: records ATTITUDE at a known rate until killed.

Usage: python -m tests.gcs.recording.crash_writer PATH RATE_HZ MAX_SECONDS
Prints the number of messages recorded after every batch (one line each).
"""

import sys
import time

from pymavlink.dialects.v20 import ardupilotmega as mav

from gcs.recording.recorder import Direction, FlightRecorder

BATCH = 10


def main() -> int:
    path, rate_hz, max_s = sys.argv[1], float(sys.argv[2]), float(sys.argv[3])
    link = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    rec = FlightRecorder(path, flush_interval_s=0.5)
    start = time.monotonic()
    n = 0
    while time.monotonic() - start < max_s:
        for _ in range(BATCH):
            msg = link.decode(bytearray(mav.MAVLink_attitude_message(n, 0.1, 0.2, 0.3, 0, 0, 0).pack(link)))
            rec.record_mavlink(Direction.RX, 1, msg)
            n += 1
        print(n, flush=True)
        delay = start + n / rate_hz - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    rec.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
