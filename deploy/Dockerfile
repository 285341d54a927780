# The selftransfer runtime image: the binary and the libtorch libraries it loads, run as a
# non-root user. Build it with deploy/build-image (which stages deploy/dist/ first):
#
#   deploy/build-image                                   # base: debian:bookworm-slim
#   deploy/build-image --base selftransfer/debian:bookworm-slim   # a locally built base
#
# The binary is built on the host against the same Debian (glibc 2.36) as the base.
ARG BASE=debian:bookworm-slim
FROM ${BASE}
RUN groupadd --system --gid 10001 selftransfer \
 && useradd --system --uid 10001 --gid 10001 --home-dir /data --shell /usr/sbin/nologin selftransfer \
 && mkdir -p /data/runs && chown -R selftransfer:selftransfer /data
COPY dist/lib/ /opt/selftransfer/lib/
COPY dist/selftransfer /usr/local/bin/selftransfer
ENV LD_LIBRARY_PATH=/opt/selftransfer/lib \
    RUST_LOG=info
USER selftransfer
WORKDIR /data
VOLUME ["/data"]
EXPOSE 50051 50052 9090
ENTRYPOINT ["selftransfer"]
CMD ["--help"]
