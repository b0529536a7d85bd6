"""rmw_zenoh's wire, as its code after PR #648 writes it (pure: no zenoh import).

- A topic's samples go on ``<domain>/<topic without its outer '/'>/<pkg>::msg::dds_::<Name>_/RIHS01_<hash>``,
  as CDR (little-endian, header ``00 01 00 00``) with no Zenoh encoding.
- Every sample carries an attachment (written by :mod:`bus.ros2.node` with Zenoh's serialiser): int64
  sequence number from 1, int64 source timestamp in ns, then the entity's 16-byte GID.
- Each node, publisher and subscription declares a liveliness token
  ``@ros2_lv/<domain>/<zid>/<nid>/<eid>/<NN|MP|MS>/<enclave>/<namespace>/<node>[/<topic>/<type>/<hash>/<qos>]``,
  each component's '/' written '%'; ``ros2 node list`` and ``ros2 topic list`` read these.
- An entity's GID is the XXH3-128 of its token, low 64 bits then high 64, little-endian.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import xxhash

from fleet.core.names import ROS_NAME_PATTERN, ROS_TOPIC_PATTERN

ADMIN_SPACE = "@ros2_lv"
NODE, PUBLISHER, SUBSCRIPTION = "NN", "MP", "MS"
SLASH_REPLACEMENT = "%"
# rmw_zenoh's own QoS defaults (its qos.cpp): a token leaves a field empty where the entity's QoS equals them
DEFAULT_DEPTH = 42
RELIABLE, BEST_EFFORT = 1, 2  # rmw_qos_reliability_policy_e
TRANSIENT_LOCAL, VOLATILE = 1, 2  # rmw_qos_durability_policy_e


def mangle(name: str) -> str:
    """A name as one token component: '/' written '%' (an empty namespace or enclave, ``/``, is ``%``)."""
    return name.replace("/", SLASH_REPLACEMENT) if name else SLASH_REPLACEMENT


def dds_type(ros_type: str) -> str:
    """``pkg/msg/Name`` as rmw_zenoh names it in keys: ``pkg::msg::dds_::Name_``."""
    package, kind, name = check_type(ros_type)
    return f"{package}::{kind}::dds_::{name}_"


def check_type(ros_type: str) -> tuple[str, str, str]:
    """The three parts of a ``pkg/msg/Name`` type; ValueError for anything else."""
    parts = ros_type.split("/")
    if len(parts) != 3 or parts[1] != "msg" or not all(parts):
        raise ValueError(f"{ros_type!r} is no ROS 2 message type (pkg/msg/Name)")
    return parts[0], parts[1], parts[2]


def check_topic(topic: str) -> str:
    """A fully qualified ROS 2 topic name (``/v1/pose``); ValueError for anything else."""
    if not re.match(ROS_TOPIC_PATTERN, topic):
        raise ValueError(f"{topic!r} is no fully qualified ROS 2 topic name (like /v1/pose: '/'-separated words of "
                         "letters, digits and '_', none starting with a digit)")
    return topic


def topic_key(domain: int, topic: str, ros_type: str, type_hash: str) -> str:
    """The Zenoh key a topic's samples are put on."""
    return f"{domain}/{check_topic(topic).strip('/')}/{dds_type(ros_type)}/{type_hash}"


def any_hash_key(domain: int, topic: str, ros_type: str) -> str:
    """The key expression a subscription listens on: any type hash, since Humble writes ``TypeHashNotSupported``."""
    return f"{domain}/{check_topic(topic).strip('/')}/{dds_type(ros_type)}/*"


@dataclass(frozen=True)
class Qos:
    """The QoS a publisher or subscription declares (reliable, volatile, keep last `depth` by default: ROS 2's
    default profile, which tf2's broadcaster uses with depth 100)."""

    reliable: bool = True
    transient_local: bool = False
    depth: int = 10

    def __post_init__(self) -> None:
        if self.depth < 1:
            raise ValueError(f"QoS depth must be >= 1, got {self.depth}")

    @property
    def token_text(self) -> str:
        """``rel:dur:hist,depth:dl_s,dl_ns:ls_s,ls_ns:liv,lease_s,lease_ns`` with rmw_zenoh's defaults left empty
        (keep last, infinite deadline, lifespan and lease, automatic liveliness)."""
        reliability = "" if self.reliable else str(BEST_EFFORT)
        durability = "" if self.transient_local else str(VOLATILE)
        depth = "" if self.depth == DEFAULT_DEPTH else str(self.depth)
        return f"{reliability}:{durability}:,{depth}:,:,:,,"


@dataclass(frozen=True)
class NodeName:
    """Who a node is on the graph: its domain, session, id, name, namespace and enclave."""

    domain: int
    zid: str
    node_id: int
    name: str
    namespace: str = "/"
    enclave: str = "/"

    def __post_init__(self) -> None:
        if not 0 <= self.domain <= 232:
            raise ValueError(f"ROS 2 domain id must be in 0..232, got {self.domain}")
        if not re.match(ROS_NAME_PATTERN, self.name):
            raise ValueError(f"{self.name!r} is no ROS 2 node name (letters, digits and '_', not starting with a digit)")


def entity_token(node: NodeName, entity_id: int, kind: str, topic: str | None = None, ros_type: str | None = None,
                 type_hash: str | None = None, qos: Qos | None = None) -> str:
    """The liveliness token of a node (`kind` :data:`NODE`, `entity_id` its own id) or of one of its
    publishers or subscriptions (`kind` :data:`PUBLISHER` or :data:`SUBSCRIPTION`, with topic, type, hash and QoS)."""
    parts = [ADMIN_SPACE, str(node.domain), node.zid, str(node.node_id), str(entity_id), kind,
             mangle(node.enclave), mangle(node.namespace), mangle(node.name)]
    if kind not in (NODE, PUBLISHER, SUBSCRIPTION):
        raise ValueError(f"entity kind must be {NODE}, {PUBLISHER} or {SUBSCRIPTION}, got {kind!r}")
    if kind == NODE:
        if topic is not None:
            raise ValueError("a node's token has no topic")
        return "/".join(parts)
    if topic is None or ros_type is None or type_hash is None or qos is None:
        raise ValueError(f"a {kind} token needs its topic, type, hash and QoS")
    return "/".join([*parts, mangle(check_topic(topic)), mangle(dds_type(ros_type)), mangle(type_hash), qos.token_text])


def gid(token: str) -> bytes:
    """An entity's 16-byte GID: the XXH3-128 of its liveliness token, low 64 bits then high 64, little-endian."""
    return xxhash.xxh3_128(token.encode()).intdigest().to_bytes(16, "little")
