# Bundled fixtures for kapture layouts: "berlin" (device ids with spaces, 3 photos) and "m1x" (NAVER's rig layout,
# 0-byte image placeholders, so the workflow ingests with --no-check-images and stops before crops). Runs in CI.
name: kapture-layouts
kind: kapture
description: kapture's berlin and m1x samples.
root: ../tests/fixtures/kapture/samples
scenes: [berlin/kapture, m1x]
