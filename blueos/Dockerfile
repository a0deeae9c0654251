# BlueOS extension: `visnav nav --live` on the vehicle computer (build from the repository root:
#   docker build -f blueos/Dockerfile -t underwater-visnav/live:0.1.0 .).
# The install steps are blueos/install.sh, which the tests run outside Docker.
FROM python:3.11-slim-bookworm

COPY pyproject.toml setup.py MANIFEST.in README.md /app/
COPY configs /app/configs
COPY stereo_rig /app/stereo_rig
COPY recon /app/recon
COPY visnav /app/visnav
COPY blueos /app/blueos
RUN PYTHON=python3 /app/blueos/install.sh /app

# the extension's settings (edit them in the Extensions Manager): the autopilot through BlueOS's MAVLink router
# (a UDP client endpoint to 127.0.0.1:14660), the A50 on its static address, the capture folder of the pairs
ENV VISNAV_LIVE_ARGS="--mavlink udpin:127.0.0.1:14660 --dvl-tcp 192.168.2.95:16171 --out /data/live.tum"

LABEL version="0.1.0"
LABEL permissions='\
{\
  "NetworkMode": "host",\
  "HostConfig": {\
    "NetworkMode": "host",\
    "Binds": ["/usr/blueos/extensions/visnav:/data"]\
  }\
}'
LABEL authors='[\
  {\
    "name": "underwater-visnav contributors",\
    "email": "visnav@example.org"\
  }\
]'
LABEL company='{\
  "about": "Underwater stereo vision and navigation: vision-aided INS for ArduSub vehicles",\
  "name": "underwater-visnav",\
  "email": "visnav@example.org"\
}'
LABEL type="device-integration"
LABEL tags='[\
  "navigation",\
  "positioning",\
  "doppler-velocity-log",\
  "computer-vision"\
]'
LABEL readme="https://raw.githubusercontent.com/underwater-visnav/underwater-visnav/{tag}/blueos/README.md"
LABEL links='{\
  "website": "https://github.com/underwater-visnav/underwater-visnav",\
  "support": "https://github.com/underwater-visnav/underwater-visnav/issues"\
}'
LABEL requirements="core >= 1.1"

ENTRYPOINT ["/bin/sh", "-c", "exec visnav nav --live $VISNAV_LIVE_ARGS"]
