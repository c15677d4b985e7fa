# GitLab CI: the same gate; GitLab shows the JUnit in the merge request
hil-gate:
  image: python:3.11
  rules:
    - changes: [gains.bin, gains.hil.toml, requirements.toml, test_gains.py]
  script:
    - git clone --depth 1 https://gitlab.example.com/your-org/flexarm-hil.git   # the tool
    - make -C flexarm-hil setup fmu firmware engine
    - export PATH="$PWD/flexarm-hil/.venv/bin:$PATH"
    - hil validate-gains gains.bin --json > validate.json
    - hil test gains.hil.toml --coverage --junit junit.xml --html report.html --out runs/gate
    - python -m pytest test_gains.py --junitxml=pytest-junit.xml --hil-requirements requirements.toml
  artifacts:
    when: always
    paths: [report.html, junit.xml, pytest-junit.xml, validate.json, runs/gate]
    reports:
      junit: [junit.xml, pytest-junit.xml]
      coverage_report:               # the firmware C's lines in the merge request's diff
        coverage_format: cobertura
        path: runs/gate/coverage.xml
