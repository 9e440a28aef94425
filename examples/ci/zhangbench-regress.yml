# Example GitHub Actions workflow for a repository that maintains its own calibrator:
# copy to .github/workflows/zhangbench-regress.yml in YOUR repository (not zhangbench's).
# It installs zhangbench, runs the oracle regression study on your calibrator and fails
# the job when an accuracy metric got worse than tests/zb_baseline.json allows.
name: calibration accuracy
on: [push, pull_request]

jobs:
  zhangbench:
    runs-on: ubuntu-latest
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: "3.11"
      - name: install your calibrator and zhangbench
        run: |
          python -m pip install --upgrade pip
          python -m pip install .                      # your package (numpy, OpenCV, ...)
          python -m pip install "zhangbench @ git+https://github.com/YOUR-ORG/zhangbench"   # or a wheel
      - name: accuracy regression
        run: |
          zhangbench regress \
            --calibrator "cmd:python tools/my_calibrator.py {observations} {output}" \
            --studies regress_oracle \
            --baseline tests/zb_baseline.json \
            --junit zb-junit.xml --summary zb-summary.md --quiet
      - name: show the summary on the run page
        if: always()
        run: cat zb-summary.md >> "$GITHUB_STEP_SUMMARY"
      - uses: actions/upload-artifact@v4
        if: always()
        with:
          name: zhangbench-regress
          path: |
            zb-junit.xml
            zb-summary.md
            zb-summary.png
