# The learner image: nothing but the learner binary, the shared libraries it links and the
# dynamic loader, at the paths ldd reports. No shell, no package manager, nothing to pull.
# Built by deploy/build-images.sh, which stages rootfs/ in a temporary build context.
FROM scratch
COPY rootfs/ /
# /data is where the named volume (compose) or the claim (k8s) is mounted; owned by the
# unprivileged user so a fresh volume, seeded from the image, is writable by it.
COPY --chown=10001:10001 data/ /data/
USER 10001:10001
EXPOSE 50051
ENTRYPOINT ["/learner"]
CMD ["--listen", "0.0.0.0:50051", "--data", "/data"]
