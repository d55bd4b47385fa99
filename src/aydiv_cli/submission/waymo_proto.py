"""`waymo.open_dataset.Objects` message classes built from the official field numbers.

No TensorFlow and no waymo-open-dataset package: the descriptors below restate the fields
of `waymo_open_dataset/label.proto` (Label, Label.Box) and `protos/metrics.proto` (Object,
Objects) that a 3D detection prediction file uses, with their official numbers and types
(proto2), in a private descriptor pool so that an installed waymo-open-dataset never
clashes with them:

    Label.Box:  center_x 1, center_y 2, center_z 3 (double), width 4, length 5, height 6,
                heading 7 (double)
    Label:      box 1 (Box), type 3 (enum Label.Type: 0 UNKNOWN, 1 VEHICLE, 2 PEDESTRIAN,
                3 SIGN, 4 CYCLIST), id 4 (string)
    Object:     object 1 (Label), score 2 (float, default 1.0), overlap_with_nlz 3 (bool),
                context_name 4 (string), frame_timestamp_micros 5 (int64),
                camera_name 6 (enum CameraName.Name)
    Objects:    objects 1 (repeated Object)

Fields a prediction file does not use (Label.metadata, keypoints, NLZ objects) are left
out; a parser skips unknown fields, so files written by the official classes decode here.
"""

from __future__ import annotations

from functools import cache

from google.protobuf import descriptor_pb2, descriptor_pool

PACKAGE = "waymo.open_dataset"
F = descriptor_pb2.FieldDescriptorProto
WAYMO_TYPES = {"UNKNOWN": 0, "VEHICLE": 1, "PEDESTRIAN": 2, "SIGN": 3, "CYCLIST": 4}
CAMERA_NAMES = ("UNKNOWN", "FRONT", "FRONT_LEFT", "FRONT_RIGHT", "SIDE_LEFT", "SIDE_RIGHT")


def _field(msg, name: str, number: int, ftype: int, type_name: str = "", default: str = ""):
    label = F.LABEL_REPEATED if name == "objects" else F.LABEL_OPTIONAL
    f = msg.field.add(name=name, number=number, type=ftype, label=label)
    if type_name:
        f.type_name = f".{PACKAGE}.{type_name}"
    if default:
        f.default_value = default
    return f


def _file() -> descriptor_pb2.FileDescriptorProto:
    fdp = descriptor_pb2.FileDescriptorProto(
        name="aydiv/waymo_objects.proto", package=PACKAGE, syntax="proto2"
    )
    camera = fdp.message_type.add(name="CameraName")
    names = camera.enum_type.add(name="Name")
    for i, n in enumerate(CAMERA_NAMES):
        names.value.add(name=n, number=i)
    label = fdp.message_type.add(name="Label")
    box = label.nested_type.add(name="Box")
    for name, number in (
        ("center_x", 1), ("center_y", 2), ("center_z", 3), ("width", 4), ("length", 5),
        ("height", 6), ("heading", 7),
    ):  # fmt: skip
        _field(box, name, number, F.TYPE_DOUBLE)
    types = label.enum_type.add(name="Type")
    for n, v in WAYMO_TYPES.items():
        types.value.add(name=f"TYPE_{n}", number=v)
    _field(label, "box", 1, F.TYPE_MESSAGE, "Label.Box")
    _field(label, "type", 3, F.TYPE_ENUM, "Label.Type")
    _field(label, "id", 4, F.TYPE_STRING)
    obj = fdp.message_type.add(name="Object")
    _field(obj, "object", 1, F.TYPE_MESSAGE, "Label")
    _field(obj, "score", 2, F.TYPE_FLOAT, default="1")
    _field(obj, "overlap_with_nlz", 3, F.TYPE_BOOL)
    _field(obj, "context_name", 4, F.TYPE_STRING)
    _field(obj, "frame_timestamp_micros", 5, F.TYPE_INT64)
    _field(obj, "camera_name", 6, F.TYPE_ENUM, "CameraName.Name")
    objects = fdp.message_type.add(name="Objects")
    _field(objects, "objects", 1, F.TYPE_MESSAGE, "Object")
    return fdp


def _message_class(descriptor):
    try:
        from google.protobuf.message_factory import GetMessageClass
    except ImportError:  # protobuf < 4.21
        from google.protobuf.message_factory import MessageFactory

        return MessageFactory().GetPrototype(descriptor)
    return GetMessageClass(descriptor)


@cache
def objects_class():
    """The `waymo.open_dataset.Objects` message class (built once)."""
    pool = descriptor_pool.DescriptorPool()
    pool.Add(_file())
    return _message_class(pool.FindMessageTypeByName(f"{PACKAGE}.Objects"))
