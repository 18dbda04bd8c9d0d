# Recording health over one interval (normally one second), written by the recorder.

std_msgs/Header header
int64 interval_start_us     # microseconds since the Unix epoch (UTC)
int64 interval_end_us       # microseconds since the Unix epoch (UTC)
uint64 events               # DVS events received in the interval
uint64 frames               # complete APS frames received
uint64 imu_samples          # IMU samples received
uint64 usb_transfers        # bulk transfers completed
uint64 usb_bytes            # bytes received over USB
uint64 dropped_words        # words lost (queue overflow or transfer errors)
uint64 garbled_words        # words that did not decode (bad address, unknown code)
uint64 incomplete_frames    # APS frames dropped because they were incomplete
uint32 queue_depth          # transfers waiting in the reader queue at the interval's end
uint32 queue_capacity       # capacity of that queue
# GPS receiver (recorder option --gps; all 0 without one).  Appended fields: a message of
# the layout above (from an older recorder) reads as one with these fields 0.
uint64 gps_sentences        # NMEA sentences received in the interval (checksum good or absent)
uint64 gps_fixes            # fixes written to /gps/fix in the interval
uint64 gps_bad_bytes        # bytes that were no NMEA sentence: noise, a wrong baud rate, bad checksums
uint32 gps_disconnects      # times in the interval the receiver (or gpsd) went away or could not be opened
uint32 gps_no_fix_s         # seconds since the last valid fix at the interval's end (0 with a fix)
uint8 gps_state             # at the interval's end: 0 no GPS, 1 fix, 2 no fix, 3 silent, 4 disconnected
