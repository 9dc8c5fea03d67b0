# isocast on Debian 12: installs through the same set-up script as the
# README, builds, runs the test suite at build time, runs as a non-root user.
FROM debian:12
RUN apt-get update -qq && apt-get install -y -qq --no-install-recommends ca-certificates && \
    rm -rf /var/lib/apt/lists/*
WORKDIR /opt/isocast
COPY . .
RUN bash scripts/setup.sh && ctest --test-dir build --output-on-failure
RUN useradd --system --create-home isocast && chown -R isocast /opt/isocast
USER isocast
ENTRYPOINT ["/opt/isocast/build/cli/isocast"]
EXPOSE 8080
CMD ["serve", "--bind", "0.0.0.0", "--port", "8080"]
