# The actor image: nothing but the actor binary, the shared libraries it links and the dynamic
# loader, at the paths ldd reports. No shell, no package manager, nothing to pull.
# Built by deploy/build-images.sh, which stages rootfs/ in a temporary build context.
FROM scratch
COPY rootfs/ /
USER 10001:10001
ENTRYPOINT ["/actor"]
CMD ["--learner", "http://learner:50051"]
