"""The dive folder format (docs/dive-format.md): one module per kind of file, each with its reader and writer,
used by the recorders, the device replays, the simulator and every stage.

- `info`: dive.toml (DiveInfo, the sensor Mounts), the `Dive` folder and the path of every stream;
- `pairs`: stereo/frames.csv and the left/right images;
- `velocities`: VEL.csv, the vision velocities of the odometry;
- `imu`, `depth`, `mag`: nav/imu.csv, nav/depth.csv, nav/mag.csv (on `csv_table`);
- `dvl`: nav/dvl.jsonl, Water Linked A50 JSON reports (the JSON line parser);
- `gps`: nav/gps.nmea, NMEA GGA/RMC sentences (the sentence parser);
- `origin`: the geodetic origin of the local NED ([origin] in dive.toml, else the first GPS fix);
- `events`: truth/events.csv of a simulated dive;
- `stream_stats`: what a reader skipped and where, and the line splitter the readers share.

Light on imports (numpy; OpenCV only in `pairs`): a vehicle computer imports them.
"""
