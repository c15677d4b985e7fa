"""A Linux guest with SocketCAN for the tests that need it (docs/how-to/guest-socketcan.md).

The host kernel here has no CAN; Debian's has (vcan as a module). The guest
boots that kernel under QEMU (TCG, ``-cpu max``: numpy needs the newer
instruction sets) with no network device, from a small initramfs (busybox
and the virtio and 9p modules) that mounts the host's root read-only over
virtio-9p (``multidevs=remap``: the host's /proc, /sys and /dev are mount
roots with the same inode number, and without the remap the guest took them
for one directory, so its own /proc ended up under sysfs) (so that a clone under /tmp is there too), puts tmpfs on /run
(TMPDIR=/run/tmp) and /dev/shm, loads can, can_raw and
vcan, brings loopback up and runs one shell script as root in the host's
tree, from a writable share (``/mnt``: the script, its output, its exit
code). Nothing of the guest outlives :func:`run`: QEMU runs in a process
group of its own and is killed with it on any exit.

    python tests/guest.py 'ip link'        # a script in the guest; prints its output, exits with its code
"""

from __future__ import annotations

import os
import pathlib
import shutil
import signal
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
BUILD = ROOT / "build" / "guest"
#: the modules the initramfs loads to reach the root (in order); CAN comes from the root itself
BOOT_MODULES = ("drivers/virtio/virtio_ring", "drivers/virtio/virtio", "drivers/virtio/virtio_pci_modern_dev",
                "drivers/virtio/virtio_pci_legacy_dev", "drivers/virtio/virtio_pci", "fs/netfs/netfs",
                "fs/fscache/fscache", "net/9p/9pnet", "net/9p/9pnet_virtio", "fs/9p/9p")
QEMU = "qemu-system-x86_64"

INIT = r"""#!/bin/busybox sh
B=/bin/busybox
$B mount -t proc proc /proc
$B mount -t sysfs sys /sys
$B mount -t devtmpfs dev /dev
for m in MODULES; do $B insmod /lib/modules/$m.ko || echo "guest: insmod $m failed"; done
$B mount -t 9p -o trans=virtio,version=9p2000.L,ro,cache=loose,msize=512000 hostroot /newroot || echo "guest: no root"
$B mount -t 9p -o trans=virtio,version=9p2000.L,msize=512000 work /newroot/mnt || echo "guest: no work share"
$B mount -t proc proc /newroot/proc || echo "guest: no /proc"
$B mount -t sysfs sys /newroot/sys || echo "guest: no /sys"
$B mount -t devtmpfs dev /newroot/dev || echo "guest: no /dev"
$B mount -t tmpfs run /newroot/run
$B mkdir -p /newroot/run/tmp
$B mkdir -p /newroot/dev/shm && $B mount -t tmpfs shm /newroot/dev/shm
$B chroot /newroot /bin/sh -c 'ip link set lo up; modprobe can && modprobe can_raw && modprobe vcan; \
  cd /mnt && HOME=/run/tmp TMPDIR=/run/tmp MPLCONFIGDIR=/mnt/mpl PYTHONDONTWRITEBYTECODE=1 sh /mnt/script.sh > /mnt/output.txt 2>&1; echo $? > /mnt/rc'
$B sync
$B poweroff -f
"""


class GuestUnavailable(RuntimeError):
    """The guest cannot start here: the reason (no QEMU, no kernel with vcan, not root)."""


def kernel() -> tuple[pathlib.Path, pathlib.Path]:
    """The Debian kernel image and its module tree (the newest installed)."""
    images = sorted(pathlib.Path("/boot").glob("vmlinuz-*"))
    for image in reversed(images):
        version = image.name.removeprefix("vmlinuz-")
        mods = pathlib.Path("/lib/modules") / version
        if (mods / "kernel" / "drivers" / "net" / "can" / "vcan.ko").exists() or any(
                (mods / "kernel" / "drivers" / "net" / "can").glob("vcan.ko*")):
            return image, mods
    raise GuestUnavailable("no kernel with the vcan module in /boot and /lib/modules (Debian: linux-image-amd64)")


def check() -> None:
    """Raise GuestUnavailable naming what is missing."""
    if os.geteuid() != 0:
        raise GuestUnavailable("not root: the guest shares the host's root read-only as root (make test-socketcan "
                               "as root)")
    for tool, package in ((QEMU, "qemu-system-x86"), ("busybox", "busybox-static")):
        if shutil.which(tool) is None:
            raise GuestUnavailable(f"{tool} not found (Debian: {package}; make guest-tools as root)")
    kernel()


def initramfs() -> pathlib.Path:
    """build/guest/initramfs.gz, made again where the kernel or this file changed."""
    image, mods = kernel()
    out = BUILD / "initramfs.gz"
    stamp = BUILD / "initramfs.for"
    key = f"{image} {image.stat().st_mtime_ns} {pathlib.Path(__file__).stat().st_mtime_ns}"
    if out.exists() and stamp.exists() and stamp.read_text() == key:
        return out
    tree = BUILD / "initramfs"
    shutil.rmtree(tree, ignore_errors=True)
    for d in ("bin", "lib/modules", "proc", "sys", "dev", "newroot"):
        (tree / d).mkdir(parents=True)
    busybox = pathlib.Path(shutil.which("busybox"))
    shutil.copy(busybox, tree / "bin" / "busybox")
    names = []
    for m in BOOT_MODULES:
        src = mods / "kernel" / f"{m}.ko"
        if not src.exists():
            raise GuestUnavailable(f"{src} missing: the kernel's 9p and virtio modules are needed")
        shutil.copy(src, tree / "lib" / "modules" / src.name)
        names.append(src.stem)
    (tree / "init").write_text(INIT.replace("MODULES", " ".join(names)))
    (tree / "init").chmod(0o755)
    files = subprocess.run(["find", "."], cwd=tree, capture_output=True, text=True, check=True).stdout
    cpio = subprocess.run(["cpio", "-o", "-H", "newc", "--quiet"], cwd=tree, input=files.encode(),
                          capture_output=True, check=True).stdout
    import gzip

    out.write_bytes(gzip.compress(cpio, 1))
    stamp.write_text(key)
    return out


def font_cache() -> pathlib.Path:
    """matplotlib's font list, made once on the host (build/guest/mpl) for the
    guest's matplotlib (MPLCONFIGDIR=/mnt/mpl, a copy in the share): the
    fonts are the host's own files, under the same paths there, and the guest
    would otherwise scan them anew in every boot (tens of seconds under TCG)."""
    cache = BUILD / "mpl"
    if not any(cache.glob("fontlist-*.json")):
        cache.mkdir(parents=True, exist_ok=True)
        subprocess.run([sys.executable, "-c", "import matplotlib.font_manager"], check=True,
                       env={**os.environ, "MPLCONFIGDIR": str(cache)}, capture_output=True, timeout=300)
    return cache


def run(script: str, timeout_s: float = 900.0, memory_mb: int = 3072, cpus: int = 2,
        work: pathlib.Path | None = None, files: dict[str, str] | None = None) -> tuple[int, str, float]:
    """Run ``script`` (sh) as root in a fresh guest; (its exit code, its
    output, the guest's wall time in s). ``work``: the folder shared as
    /mnt (default a new one under build/guest), where the script can leave
    files for the host; ``files``: more files put there first (name -> text)."""
    check()
    image, _ = kernel()
    ramfs = initramfs()
    work = pathlib.Path(work or BUILD / f"work-{os.getpid()}")
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    (work / "script.sh").write_text(script)
    shutil.copytree(font_cache(), work / "mpl")
    for name, text in (files or {}).items():
        (work / name).write_text(text)
    argv = [QEMU, "-accel", "tcg", "-cpu", "max", "-m", str(memory_mb), "-smp", str(cpus), "-nographic",
            "-no-reboot", "-nic", "none", "-monitor", "none", "-serial", f"file:{work / 'console.txt'}",
            "-kernel", str(image), "-initrd", str(ramfs), "-append", "console=ttyS0 quiet panic=-1",
            "-fsdev", "local,id=r,path=/,security_model=none,readonly=on,multidevs=remap",
            "-device", "virtio-9p-pci,fsdev=r,mount_tag=hostroot",
            "-fsdev", f"local,id=w,path={work},security_model=none",
            "-device", "virtio-9p-pci,fsdev=w,mount_tag=work"]
    t0 = time.time()
    proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)
    try:
        _, err = proc.communicate(timeout=timeout_s)
    except BaseException:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        raise
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    wall = time.time() - t0
    output = (work / "output.txt").read_text(errors="replace") if (work / "output.txt").exists() else ""
    try:
        code = int((work / "rc").read_text().strip())
    except (OSError, ValueError):
        console = (work / "console.txt").read_text(errors="replace")[-2000:] if (work / "console.txt").exists() \
            else ""
        raise RuntimeError(f"the guest ended without the script's exit code (qemu {proc.returncode}: "
                           f"{err.decode(errors='replace')[-500:]}; console: {console})") from None
    return code, output, wall


if __name__ == "__main__":
    try:
        rc, out, wall = run(" ".join(sys.argv[1:]) or "uname -a")
    except GuestUnavailable as e:
        print(f"guest: {e}", file=sys.stderr)
        sys.exit(77)
    sys.stdout.write(out)
    print(f"[guest: exit {rc}, {wall:.1f} s]", file=sys.stderr)
    sys.exit(rc)
