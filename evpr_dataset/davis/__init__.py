"""The DAVIS346 driver: pure Python over pyusb, no vendor SDK.

Layers (DESIGN §5): :mod:`~evpr_dataset.davis.constants` (identity, register map, word
codes, with sources), :mod:`~evpr_dataset.davis.biases` (encodings, the chip's biases,
YAML presets), the pure word stream: :mod:`~evpr_dataset.davis.words` (what decoder and
encoder share), :mod:`~evpr_dataset.davis.decoder` and :mod:`~evpr_dataset.davis.encoder`
(the mock uses only the encoder), :mod:`~evpr_dataset.davis.transport` (the only ``usb``
importer), :mod:`~evpr_dataset.davis.config` (what the camera is, how it is set up),
:mod:`~evpr_dataset.davis.device` (:class:`Davis346`),
:mod:`~evpr_dataset.davis.urls` (device URLs and their schemes) and
:mod:`~evpr_dataset.davis.capture` (recording a camera into a writer)::

    from evpr_dataset.davis import DeviceConfig, load_preset, open_device, capture
    from evpr_dataset.recording import RecordingWriter

    with open_device("usb://") as cam, RecordingWriter("run.mcap") as rec:
        cam.configure(DeviceConfig(biases=load_preset("ddd17")))
        capture(cam, rec, duration_s=60)
"""

from __future__ import annotations

from evpr_dataset.davis.biases import (
    DAVIS346_BIASES,
    BiasSet,
    CoarseFineBias,
    ShiftedSourceBias,
    VdacBias,
    available_presets,
    load_preset,
)
from evpr_dataset.davis.capture import (
    CaptureObserver,
    CaptureResult,
    CaptureStatus,
    RecordingSink,
    capture,
)
from evpr_dataset.davis.config import ClockAnchor, DeviceConfig, DeviceInfo
from evpr_dataset.davis.decoder import Decoder, DecoderStats
from evpr_dataset.davis.device import Davis346, DeviceBatch
from evpr_dataset.davis.encoder import Encoder
from evpr_dataset.davis.errors import (
    BiasError,
    CameraError,
    DeviceBusyError,
    DeviceConfigError,
    DeviceDisconnectedError,
    DeviceNotFoundError,
    DevicePermissionError,
    DeviceStallError,
    DeviceTimeoutError,
    DeviceUrlError,
    FirmwareVersionError,
    LibusbMissingError,
    ProtocolError,
    UnsupportedDeviceError,
)
from evpr_dataset.davis.transport import CameraInfo, UsbTransport, list_cameras
from evpr_dataset.davis.urls import open_device, parse_device_url, register_url_scheme
from evpr_dataset.davis.words import StreamLayout

__all__ = [
    "DAVIS346_BIASES", "BiasError", "BiasSet", "CameraError", "CameraInfo", "CaptureObserver",
    "CaptureResult",
    "CaptureStatus", "ClockAnchor", "CoarseFineBias", "Davis346", "Decoder", "DecoderStats",
    "DeviceBatch", "DeviceBusyError", "DeviceConfig", "DeviceConfigError",
    "DeviceDisconnectedError", "DeviceInfo", "DeviceNotFoundError", "DevicePermissionError",
    "DeviceStallError", "DeviceTimeoutError", "DeviceUrlError", "Encoder",
    "FirmwareVersionError", "LibusbMissingError", "ProtocolError", "RecordingSink",
    "ShiftedSourceBias", "StreamLayout", "UnsupportedDeviceError", "UsbTransport", "VdacBias",
    "available_presets", "capture", "list_cameras", "load_preset", "open_device",
    "parse_device_url", "register_url_scheme",
]
