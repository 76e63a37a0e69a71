# The cockpit in a container. Build: docker build -t cockpit .   Run: docker run --rm -v $PWD/out:/data cockpit
FROM python:3.11-slim
WORKDIR /opt/cockpit
COPY pyproject.toml README.md ./
COPY kinematics ./kinematics
COPY app ./app
RUN pip install --no-cache-dir .
VOLUME /data
WORKDIR /data
# Until the server lands: the main job on the default robot, written to the data volume.
CMD ["sh", "-c", "cockpit simulate --robot kr360-rail --poses 200 --effects seed --seed 1 --out /data/kr360_meas.csv --truth /data/kr360_truth.json && cockpit predict /data/kr360_meas.csv --out /data/kr360_nominal.csv"]
