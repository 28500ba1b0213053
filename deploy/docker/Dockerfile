# The Undriven server image: built on Debian bookworm with Debian's -dev
# packages, run on bookworm-slim as a non-root user with the shipped models.
#   docker build -f deploy/docker/Dockerfile -t undriven:1 .
#   docker run --rm -p 50051:50051 -p 9464:9464 undriven:1
# The same image runs the trainer (entrypoint undriven-train, deploy/k8s/trainer-job.yaml).
# tests/deploy/check_deploy.py checks the file in the test suite (every COPY
# source exists, every target is built by CMake, every library the binaries
# link is installed in the run stage); deploy/docker/test.sh builds the image,
# runs it, waits for SERVING, streams frames through it and stops it.

FROM debian:bookworm AS build
RUN apt-get update \
 && apt-get install -y --no-install-recommends build-essential cmake pkg-config \
      libeigen3-dev libabsl-dev libgtest-dev libgmock-dev libbenchmark-dev \
      libgrpc++-dev protobuf-compiler-grpc libprotobuf-dev protobuf-compiler \
      prometheus-cpp-dev zlib1g-dev libcivetweb-dev \
 && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY CMakeLists.txt ./
COPY proto proto
COPY engine engine
COPY server server
COPY client client
COPY tests tests
COPY benchmarks benchmarks
RUN cmake -S . -B build -DCMAKE_BUILD_TYPE=Release -DBUILD_TESTING=OFF \
 && cmake --build build -j"$(nproc)" --target undriven-server undriven undriven-train

FROM debian:bookworm-slim
# The run-time halves of the -dev packages above (what `ldd` lists for the
# three binaries; libgrpc++1.51 also holds the reflection library that
# --reflection loads).
RUN apt-get update \
 && apt-get install -y --no-install-recommends ca-certificates libcivetweb1 \
      libgrpc++1.51 libgrpc29 libprotobuf32 libabsl20220623 libprometheus-cpp-core1.0 \
      libprometheus-cpp-pull1.0 libc-ares2 libre2-9 libssl3 zlib1g \
 && rm -rf /var/lib/apt/lists/* \
 && useradd --system --uid 10001 --home-dir /srv/undriven --shell /usr/sbin/nologin undriven
COPY --from=build /src/build/server/undriven-server /src/build/client/undriven \
     /src/build/engine/undriven-train /usr/local/bin/
COPY models /srv/undriven/models
USER 10001
EXPOSE 50051 9464
# grpc.health.v1 Check: healthy only when SERVING (draining replicas are not).
HEALTHCHECK --interval=10s --timeout=5s --start-period=30s \
  CMD ["undriven", "health", "--server=127.0.0.1:50051"]
ENTRYPOINT ["undriven-server", "--host=0.0.0.0", "--metrics_host=0.0.0.0", \
            "--model_root=/srv/undriven/models", "--models=face,body"]
