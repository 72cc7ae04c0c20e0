import os

import warp as wp

wp.config.quiet = True
wp.init()


def pytest_addoption(parser):
    parser.addoption(
        "--device",
        default=os.environ.get("SPHCLOTH_TEST_DEVICE", "cpu"),
        help="device of the tests' models and Warp's default device: cpu (default) or cuda[:N]; the tests name 'cpu', "
        "and with cuda every model they build through ModelBuilder.finalize (Run, run_scene, the in-process command "
        "line) is built there instead; arrays a test makes on 'cpu' itself, and subprocesses, stay on CPU",
    )


def pytest_configure(config):
    device = config.getoption("--device")
    if device == "cpu":
        return
    import pytest

    import sphcloth.model

    resolve = sphcloth.model.resolve_device
    try:
        wanted = resolve(device)
    except sphcloth.model.ModelError as e:  # an unknown or absent device: one line, before any test
        raise pytest.UsageError(f"--device: {e}") from None
    wp.set_device(wanted)
    # every device request goes through model.resolve_device, looked up at call time
    sphcloth.model.resolve_device = lambda d: wanted if d in (None, "auto", "cpu") else resolve(d)
