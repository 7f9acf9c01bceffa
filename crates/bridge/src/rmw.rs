//! `rmw_zenoh`'s names (ROS 2's own Zenoh middleware, Jazzy and later): the data key of
//! a topic, the liveliness tokens that make a node and its publishers and subscriptions
//! visible to `ros2 node list` / `ros2 topic list`, and the attachment every sample
//! carries. Pure: strings and bytes.
//!
//! - Data key: `<domain>/<topic without leading and trailing '/'>/<DDS type>/<RIHS01 hash>`,
//!   e.g. `0/cmd_vel/geometry_msgs::msg::dds_::Twist_/RIHS01_9c45…`.
//! - Liveliness token: `@ros2_lv/<domain>/<session zid>/<node id>/<entity id>/<kind>/
//!   <enclave>/<namespace>/<node>[/<topic>/<DDS type>/<hash>/<qos>]`, kinds `NN` (node),
//!   `MP` (publisher), `MS` (subscription); every `/` inside a name becomes `%` (so the
//!   root namespace and enclave are `%`).
//! - QoS: `<reliability>:<durability>:<history>,<depth>:<deadline s>,<ns>:<lifespan s>,
//!   <ns>:<liveliness>,<lease s>,<ns>` with rmw's enum numbers; an empty field is the
//!   default.
//! - Attachment: sequence number (i64 LE), source timestamp (i64 LE, ns), then the
//!   16-byte publisher GID with its length (a byte, 16) first: 33 bytes.

use sha2::{Digest, Sha256};

use crate::ros2::type_hash::{dds_type_name, rihs01};

/// The admin space of rmw_zenoh's liveliness tokens.
pub const ADMIN_SPACE: &str = "@ros2_lv";
/// Bytes of an rmw_zenoh sample attachment.
pub const ATTACHMENT_BYTES: usize = 33;

/// Reliable, volatile, keep-last 10: what `rclcpp` gives a topic by default (rmw enum
/// numbers: RELIABLE = 1, VOLATILE = 2, KEEP_LAST = 1); deadline, lifespan and
/// liveliness left at their defaults.
pub const QOS_RELIABLE_KEEP_LAST_10: &str = "1:2:1,10:,:,:,,";

/// A publisher or a subscription of the bridge's node.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EntityKind {
    Publisher,
    Subscription,
}

impl EntityKind {
    fn code(&self) -> &'static str {
        match self {
            EntityKind::Publisher => "MP",
            EntityKind::Subscription => "MS",
        }
    }
}

/// `/` → `%`, as rmw_zenoh mangles names inside a token.
fn mangle(name: &str) -> String {
    name.replace('/', "%")
}

/// The fully qualified topic: `/<namespace>/<topic>` (no doubled or trailing slash).
pub fn qualified_topic(namespace: &str, topic: &str) -> String {
    let parts: Vec<&str> = namespace
        .split('/')
        .chain(topic.split('/'))
        .filter(|p| !p.is_empty())
        .collect();
    format!("/{}", parts.join("/"))
}

/// The node's namespace as ROS writes it: `/` for the root, `/robot1` otherwise.
pub fn qualified_namespace(namespace: &str) -> String {
    let trimmed = namespace.trim_matches('/');
    format!("/{trimmed}")
}

/// The data key of `topic` (fully qualified) of ROS type `type_name`; `None` for a type
/// whose hash the bridge cannot compute.
pub fn topic_key(domain_id: u32, topic: &str, type_name: &str) -> Option<String> {
    Some(format!(
        "{domain_id}/{}/{}/{}",
        topic.trim_matches('/'),
        dds_type_name(type_name),
        rihs01(type_name)?
    ))
}

/// Who the bridge is in the ROS graph: one node on one Zenoh session.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RmwNode {
    pub domain_id: u32,
    /// The Zenoh session id as hex (`zenoh::Session::zid()` displayed).
    pub zid: String,
    pub node_id: u32,
    /// Fully qualified (`/` or `/robot1`).
    pub namespace: String,
    pub name: String,
}

impl RmwNode {
    fn prefix(&self, entity_id: u32, kind: &str) -> String {
        format!(
            "{ADMIN_SPACE}/{}/{}/{}/{entity_id}/{kind}/%/{}/{}",
            self.domain_id,
            self.zid,
            self.node_id,
            mangle(&self.namespace),
            mangle(&self.name)
        )
    }

    /// The node's token (its entity id is its node id).
    pub fn node_token(&self) -> String {
        self.prefix(self.node_id, "NN")
    }

    /// The token of a publisher or subscription on `topic` (fully qualified).
    pub fn entity_token(
        &self,
        entity_id: u32,
        kind: EntityKind,
        topic: &str,
        type_name: &str,
    ) -> Option<String> {
        Some(format!(
            "{}/{}/{}/{}/{QOS_RELIABLE_KEEP_LAST_10}",
            self.prefix(entity_id, kind.code()),
            mangle(topic),
            dds_type_name(type_name),
            rihs01(type_name)?
        ))
    }
}

/// A publisher's GID: the first 16 bytes of the SHA-256 of its liveliness token (unique
/// per token, as rmw_zenoh's own hash of the token is).
pub fn gid(token: &str) -> [u8; 16] {
    let digest = Sha256::digest(token.as_bytes());
    let mut gid = [0u8; 16];
    gid.copy_from_slice(&digest[..16]);
    gid
}

/// The attachment of one sample.
pub fn attachment(sequence_number: i64, source_timestamp_ns: i64, gid: &[u8; 16]) -> [u8; 33] {
    let mut bytes = [0u8; ATTACHMENT_BYTES];
    bytes[..8].copy_from_slice(&sequence_number.to_le_bytes());
    bytes[8..16].copy_from_slice(&source_timestamp_ns.to_le_bytes());
    bytes[16] = 16;
    bytes[17..].copy_from_slice(gid);
    bytes
}

#[cfg(test)]
mod tests {
    use super::*;

    const TWIST_HASH: &str =
        "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a";

    #[test]
    fn data_keys_follow_rmw_zenoh() {
        assert_eq!(
            topic_key(0, "/cmd_vel", "geometry_msgs/msg/Twist").unwrap(),
            format!("0/cmd_vel/geometry_msgs::msg::dds_::Twist_/{TWIST_HASH}")
        );
        assert_eq!(
            topic_key(
                7,
                &qualified_topic("/robot1/", "/camera/image"),
                "sensor_msgs/msg/Image"
            )
            .unwrap(),
            "7/robot1/camera/image/sensor_msgs::msg::dds_::Image_/\
             RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47"
        );
        assert_eq!(topic_key(0, "/x", "no_msgs/msg/Such"), None);
    }

    #[test]
    fn liveliness_tokens_mangle_names_and_carry_type_hash_and_qos() {
        let node = RmwNode {
            domain_id: 0,
            zid: "1b98790c445491809533e78cc3304fd5".into(),
            node_id: 0,
            namespace: qualified_namespace(""),
            name: "cgfm_bridge".into(),
        };
        assert_eq!(
            node.node_token(),
            "@ros2_lv/0/1b98790c445491809533e78cc3304fd5/0/0/NN/%/%/cgfm_bridge"
        );
        let publisher = node
            .entity_token(
                3,
                EntityKind::Publisher,
                "/cmd_vel",
                "geometry_msgs/msg/Twist",
            )
            .unwrap();
        assert_eq!(
            publisher,
            format!(
                "@ros2_lv/0/1b98790c445491809533e78cc3304fd5/0/3/MP/%/%/cgfm_bridge/%cmd_vel/\
                 geometry_msgs::msg::dds_::Twist_/{TWIST_HASH}/1:2:1,10:,:,:,,"
            )
        );
        let namespaced = RmwNode {
            namespace: qualified_namespace("robot1"),
            ..node
        };
        let subscription = namespaced
            .entity_token(
                4,
                EntityKind::Subscription,
                &qualified_topic("robot1", "goal"),
                "std_msgs/msg/String",
            )
            .unwrap();
        assert!(
            subscription
                .contains("/4/MS/%/%robot1/cgfm_bridge/%robot1%goal/std_msgs::msg::dds_::String_/"),
            "{subscription}"
        );
    }

    #[test]
    fn attachments_are_33_bytes_with_a_length_prefixed_gid() {
        let gid = gid("@ros2_lv/0/x/0/1/MP/%/%/n/%t/T/H/q");
        assert_ne!(gid, [0; 16]);
        let bytes = attachment(5, 1_700_000_000_000_000_000, &gid);
        assert_eq!(bytes.len(), 33);
        assert_eq!(i64::from_le_bytes(bytes[..8].try_into().unwrap()), 5);
        assert_eq!(bytes[16], 16);
        assert_eq!(&bytes[17..], &gid);
    }
}
