# The documentation site: `make docs` builds it into build/docs/ with every warning an error (a dead link or
# anchor among them); tests/test_docs.py builds it in make test. MkDocs: the pages are Markdown already, its
# search runs in the browser with no server, and since 1.6 it checks links and anchors itself.
site_name: flexarm-hil
site_description: Hardware-in-the-loop emulation for the control firmware of a 2-DOF flexible-joint arm
docs_dir: docs
site_dir: build/docs
use_directory_urls: false
strict: true
theme:
  name: mkdocs
  highlightjs: false
  navigation_depth: 3
plugins:
  - search
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
  not_found: warn
markdown_extensions:
  - toc:
      permalink: true
  - tables
  - fenced_code
nav:
  - Home: index.md
  - Tutorial: tutorial/index.md
  - How-to guides:
      - Validate and flash a gain table: how-to/validate-and-flash.md
      - Sweep latency and quantization: how-to/sweep.md
      - Gate a firmware repository in CI: how-to/gate-ci.md
      - Trace requirements and measure coverage: how-to/trace-and-coverage.md
      - Replace the emulator with a real board: how-to/real-board.md
      - Build, emulate and flash the board image: how-to/board-image.md
      - Inject faults: how-to/inject-faults.md
      - Capture, replay and decode traffic: how-to/capture-replay.md
      - Run the rig at 2 kHz over CAN FD: how-to/can-fd.md
      - Calibrate and record over XCP: how-to/xcp.md
      - Watch a run: how-to/watch-a-run.md
      - Run the SocketCAN tests in a guest: how-to/guest-socketcan.md
  - Reference:
      - Command line: reference/cli.md
      - Exit codes: reference/exit-codes.md
      - The run folder: reference/run-folder.md
      - Gain table: reference/gain-table.md
      - Scenario file: reference/scenario-file.md
      - Sweep file: reference/sweep-file.md
      - Suite file and reports: reference/suite-file.md
      - Requirements file: reference/requirements-file.md
      - Faults and fault rules: reference/faults.md
      - Live view layout: reference/view.md
      - Captures: reference/captures.md
      - DBC and frame rules: reference/bus.md
      - Transports: reference/transports.md
      - XCP slave: reference/xcp.md
      - Plant FMU: reference/fmu.md
      - Firmware words and settings: reference/firmware.md
      - Gain-table checks: reference/validation.md
      - Bad input: reference/bad-input.md
      - Make targets and requirements: reference/make.md
  - Explanation:
      - Architecture: explanation/architecture.md
      - One control cycle: explanation/control-cycle.md
      - Lock-step and the rig: explanation/lockstep-and-rig.md
      - Fixed point in the tick: explanation/fixed-point.md
      - The solver modes: explanation/solver.md
      - Where the sweep boundary is: explanation/sweep-boundary.md
      - Processor in the loop: explanation/pil.md
      - XCP pages and the switch: explanation/xcp-pages.md
      - The live view: explanation/live-view.md
      - What firmware coverage shows: explanation/coverage.md
      - Reliability: RELIABILITY.md
      - Reproducing the paper: explanation/reproduction.md
  - Performance: PERFORMANCE.md
  - Test evidence: EVIDENCE.md
