# The cockpit server in a container: REST API, browser page and 3D scene, data in a volume, token required.
#   docker build -t cockpit .
#   docker run --rm -p 8000:8000 -v cockpit-data:/data -e COCKPIT_TOKEN=change-me cockpit
# then open http://HOST:8000/?token=change-me (the 3D scene comes through port 8000 at /scene/: viser listens on the
# container's loopback only). -e COCKPIT_ALLOWED_HOSTS=name,… restricts the Host names it answers to.
FROM python:3.11-slim
WORKDIR /opt/cockpit
COPY pyproject.toml README.md ./
COPY kinematics ./kinematics
COPY app ./app
COPY static ./static
RUN pip install --no-cache-dir .
# compile every numba kernel once at build time (numba caches its machine code; the server and its jobs load it)
ENV NUMBA_CACHE_DIR=/opt/cockpit/numba-cache
RUN python -c "from kinematics.warmup import compile_kernels; print(f'kernels compiled in {compile_kernels():.0f} s')"
ENV COCKPIT_DATA_DIR=/data
VOLUME /data
EXPOSE 8000
# binding 0.0.0.0 needs a token: the server refuses to start without COCKPIT_TOKEN
CMD ["cockpit", "serve", "--host", "0.0.0.0", "--port", "8000", "--viser-port", "8080", "--data-dir", "/data"]
