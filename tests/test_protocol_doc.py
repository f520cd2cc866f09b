"""The example frames of ``docs/protocol.md`` (section 3, "Example bytes", section 7, the
version 2 examples, and section 8, the version 3 ones), byte for byte: the fields written in the
doc against the host's decoder and encoder, the CRC against ``binascii``, and the C box's
answers to them."""

from __future__ import annotations

import binascii
import re
from pathlib import Path

import pytest
from cobs import cobs
from firmware_build import build

from ecp210.drivers.base import Status
from ecp210.drivers.box.cbox import CBox
from ecp210.drivers.protocol import DELIMITER, FRAMES, Cmd, Deframer, Hello, decode, encode

DOC = Path(__file__).resolve().parents[1] / "docs" / "protocol.md"
EXAMPLE = re.compile(r"^(\w+) (.*)\n\s+type\|payload\|crc\s*: ([0-9a-f ]+)\n"
                     r"\s+on the wire\s*: ([0-9a-f ]+)$", re.M)
FIELD = re.compile(r'(\w+)=("[^"]*"|\S+)')


def examples(version: int = 1) -> dict[str, tuple[dict[str, object], bytes, bytes]]:
    """name -> (fields as written, type|payload|crc, wire bytes) of one version's examples."""
    doc = DOC.read_text()
    text = (doc.split("### Example bytes\n", 1)[1].split("## 4.", 1)[0] if version == 1
            else doc.split(f"### Example bytes (version {version})", 1)[1].split("### ", 1)[0])
    out = {}
    for m in EXAMPLE.finditer(text):
        fields: dict[str, object] = {}
        for key, value in FIELD.findall(m.group(2)):
            if value.startswith('"'):
                fields[key] = value[1:-1]
            elif value[0].isalpha():
                fields[key] = sum(Status[v] for v in value.split("|"))
            else:
                fields[key] = float(value) if "." in value else int(value, 0)
        out[m.group(1)] = fields, bytes.fromhex(m.group(3)), bytes.fromhex(m.group(4))
    return out


EXAMPLES = examples()
EXAMPLES_V2 = examples(2)
EXAMPLES_V3 = examples(3)
BY_VERSION = {1: EXAMPLES, 2: EXAMPLES_V2, 3: EXAMPLES_V3}


def test_the_doc_has_an_example_of_every_frame() -> None:
    assert set(EXAMPLES) | set(EXAMPLES_V2) | set(EXAMPLES_V3) == {
        cls.__name__.upper().replace("FRAME", "") for cls in FRAMES.values()}
    assert {"STREAM", "TICK"} <= set(EXAMPLES_V2) and {"ZERO", "ZEROED"} <= set(EXAMPLES_V3)
    for version in (2, 3):
        examples = BY_VERSION[version]
        assert examples["HELLO"][0]["version"] == examples["INFO"][0]["version"] == version


@pytest.mark.parametrize("version,name", [(v, n) for v, examples in BY_VERSION.items()
                                          for n in sorted(examples)])
def test_the_host_reads_and_writes_each_example(version: int, name: str) -> None:
    fields, body, wire = BY_VERSION[version][name]
    assert binascii.crc_hqx(body[:-2], 0xFFFF).to_bytes(2, "little") == body[-2:]
    assert cobs.encode(body) + DELIMITER == wire
    frame = decode(wire[:-1])
    for key, value in fields.items():
        got = getattr(frame, key)
        assert got == (pytest.approx(value, rel=1e-7) if isinstance(value, float) else value)
    assert encode(frame) == wire  # type: ignore[arg-type]


def example_box(info: dict[str, object]) -> CBox:
    """The C box configured with an INFO example's scales and name."""
    build("host")
    return CBox(counts_per_m1=float(info["counts_per_m1"]),  # type: ignore[arg-type]
                counts_per_m2=float(info["counts_per_m2"]),  # type: ignore[arg-type]
                newtons_per_count=float(info["newtons_per_count"]),  # type: ignore[arg-type]
                force_limit=float(info["force_limit"]),  # type: ignore[arg-type]
                max_counts=12_500, watchdog_us=20_000, name=str(info["name"]))


def test_the_c_box_answers_the_examples_with_the_example_bytes() -> None:
    box = example_box(EXAMPLES["INFO"][0])
    box.inputs(123_456, -1000, 2000)
    box.service()
    for name in ("HELLO", "CMD", "POLL"):
        box.serial(DELIMITER + EXAMPLES[name][2])
    assert box.sent() == b"".join(DELIMITER + EXAMPLES[n][2] for n in ("INFO", "SAMPLE"))
    box.serial(DELIMITER + encode(Hello(4, 0)))  # the FAULT example's version
    assert box.sent().startswith(DELIMITER + EXAMPLES["FAULT"][2] + DELIMITER)


def test_the_c_box_streams_the_version_2_examples() -> None:
    """HELLO v2 and STREAM 1 ms at 116456 µs: T_7 = 116456 + 8 ms = 124456 µs, after a CMD seq 6
    (the TICK example's cmd_seq)."""
    box = example_box(EXAMPLES_V2["INFO"][0])
    box.inputs(116_456, -1000, 2000)
    box.service()
    box.serial(DELIMITER + EXAMPLES_V2["HELLO"][2])
    assert box.sent() == DELIMITER + EXAMPLES_V2["INFO"][2]
    box.serial(DELIMITER + EXAMPLES_V2["STREAM"][2])
    sent = b""
    for t_us in range(116_456, 124_457, 100):  # service passes at 10 kHz
        box.inputs(t_us, -1000, 2000)
        if t_us == 123_056:
            box.serial(DELIMITER + encode(Cmd(6, -2, True)))
        box.service()
        sent += box.sent()
    ticks = [decode(c) for c in Deframer().feed(sent)]
    assert [t.seq for t in ticks] == list(range(8))  # type: ignore[union-attr]
    assert sent.endswith(DELIMITER + EXAMPLES_V2["TICK"][2])


def test_the_c_box_zeroes_and_stores_scales_as_the_version_3_examples_say() -> None:
    """HELLO v3, ZERO with the encoders at -1000 and 2000: ZEROED says so, and the next SAMPLE
    reads 0 and 0 at the same place; SCALES is answered by INFO reporting them."""
    ex = EXAMPLES_V3
    box = example_box(EXAMPLES["INFO"][0])
    box.inputs(123_456, -1000, 2000)
    box.service()
    box.serial(DELIMITER + ex["HELLO"][2])
    info = decode(box.sent()[1:-1])
    assert info == decode(EXAMPLES["INFO"][2][:-1])._replace(version=3)  # type: ignore[union-attr]
    for name in ("ZERO", "POLL", "SCALES"):
        box.serial(DELIMITER + ex[name][2])
    assert box.sent() == b"".join(DELIMITER + ex[n][2] for n in ("ZEROED", "SAMPLE", "INFO"))
