# physkel daemon image: Debian 12, Python 3.11, OpenNI2 from Debian's packages, a non-root user.
#   docker build -t physkel .
#   docker run --rm --network host physkel demo                      # the bundled sample, no sensor
#   docker run --rm --network host --device /dev/bus/usb physkel serve --source auto
#   docker run --rm --network host --device /dev/video0 --group-add video physkel serve --source webcam
# --network host: Zenoh peers on this machine reach the daemon on 127.0.0.1:7447 (inside a bridge network
# use --listen tcp/0.0.0.0:7447 and -p 7447:7447, which exposes skeletons beyond the host: opt in).
# --device /dev/bus/usb passes the USB bus for a Kinect (add --group-add plugdev if its udev rule needs it).
FROM debian:bookworm-slim
RUN apt-get update \
 && apt-get install -y --no-install-recommends python3 python3-venv python3-pip \
        libopenni2-0 libopenni2-dev libusb-1.0-0 libfreenect0.5 libgl1 libglib2.0-0 \
 && rm -rf /var/lib/apt/lists/*
WORKDIR /opt/physkel
COPY pyproject.toml README.md LICENSE __init__.py __main__.py ./
COPY dynamics ./dynamics
COPY drivers ./drivers
COPY service ./service
COPY config ./config
# The image skeleton tracker (freenect:, webcam:, video: sources) comes with the vision extra (~0.9 GB of
# wheels: mediapipe, jax, OpenCV); build with --build-arg EXTRAS= for the small image without it.
ARG EXTRAS="[vision]"
RUN python3 -m venv /opt/venv && /opt/venv/bin/pip install --no-cache-dir ".${EXTRAS}"
# numba's kernel cache lives outside the (read-only) install; PHYSKEL_* variables override the config.
ENV NUMBA_CACHE_DIR=/var/cache/physkel PATH=/opt/venv/bin:$PATH
RUN useradd --system --create-home --groups plugdev physkel && mkdir -p /var/cache/physkel \
 && chown physkel /var/cache/physkel
USER physkel
# Compile the kernels at build time, so the first start only loads them.
RUN python3 -c "from physkel import dynamics; dynamics.warm_up()" \
 && physkel correct /opt/physkel/service/samples/Ges01_wavehand.csv -o /tmp/warm.physkel --mode online \
 && physkel correct /opt/physkel/service/samples/Ges01_wavehand.csv -o /tmp/warm.physkel && rm /tmp/warm.physkel
EXPOSE 7447
ENTRYPOINT ["physkel"]
CMD ["demo"]
