# GitHub Actions: validate a pushed gain table, run the suite, publish the JUnit
name: gains
on:
  push:
    paths: ["gains.bin", "gains.hil.toml", "requirements.toml", "test_gains.py"]
jobs:
  hil:
    runs-on: ubuntu-22.04
    steps:
      - uses: actions/checkout@v4
      - uses: actions/checkout@v4            # the tool, beside the firmware repository
        with: {repository: your-org/flexarm-hil, path: flexarm-hil}
      - uses: actions/setup-python@v5
        with: {python-version: "3.11"}
      - run: make -C flexarm-hil setup fmu firmware engine   # .venv, the FMUs, the C reference and node, the engine
      - run: echo "$PWD/flexarm-hil/.venv/bin" >> "$GITHUB_PATH"
      - run: hil validate-gains gains.bin --json > validate.json
      # the verdicts, the requirements' trace (runs/gate/trace.csv) and the firmware's coverage (Cobertura)
      - run: hil test gains.hil.toml --coverage --junit junit.xml --html report.html --out runs/gate
      - run: python -m pytest test_gains.py --junitxml=pytest-junit.xml --hil-requirements requirements.toml
      - if: always()
        uses: actions/upload-artifact@v4
        with:
          name: hil-report
          path: |
            report.html
            junit.xml
            pytest-junit.xml
            validate.json
            runs/gate
      - if: always()
        uses: mikepenz/action-junit-report@v4
        with: {report_paths: "junit.xml"}
