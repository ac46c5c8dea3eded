"""The checked-in generated module matches the dialect XML and pymavlink's generator."""

from __future__ import annotations

from xml.etree import ElementTree

from protocol.mavlink import generate
from protocol.mavlink import ofnav as mavlink


def test_generated_module_is_up_to_date_with_the_xml() -> None:
    assert generate.GENERATED_MODULE.read_text() == generate.generate_source(), (
        "protocol/mavlink/ofnav.py is stale: run python -m protocol.mavlink.generate"
    )


def test_every_dialect_message_is_in_the_generated_module_with_its_fields() -> None:
    root = ElementTree.parse(str(generate.DIALECT_XML)).getroot()
    messages = root.findall("messages/message")
    assert len(messages) >= 5
    for element in messages:
        msg_id = int(element.attrib["id"])
        assert 53000 <= msg_id < 53100
        cls = mavlink.mavlink_map[msg_id]
        assert cls.msgname == element.get("name")
        assert cls.fieldnames == [f.get("name") for f in element.findall("field")]


def test_dialect_ids_do_not_collide_with_common() -> None:
    from pymavlink.dialects.v20 import common

    ours = {
        int(m.attrib["id"])
        for m in ElementTree.parse(str(generate.DIALECT_XML)).getroot().findall("messages/message")
    }
    assert not ours & set(common.mavlink_map)
