//! Publishing sensor messages over ROS 2 DDS, as the robot's drivers do (sensor-data
//! QoS): what `subtrack sim --serve` and the tests use to feed `subtrack run` through
//! its real inputs.

use crate::LiveError;
use std::collections::BTreeMap;
use std::time::{Duration, Instant};
use subtrack_dds::{DdsNode, Qos, RawPublisher};

/// One DDS participant with a best-effort publisher per topic, made on first use.
pub struct SensorPublisher {
    node: DdsNode,
    pubs: BTreeMap<String, RawPublisher>,
}

impl SensorPublisher {
    /// Joins ROS 2 domain `domain_id`.
    pub fn new(domain_id: u16) -> Result<Self, LiveError> {
        Ok(Self {
            node: DdsNode::new(domain_id).map_err(LiveError::Domain)?,
            pubs: BTreeMap::new(),
        })
    }

    /// Joins the domain `ROS_DOMAIN_ID` names (`env`, its value if set), 0 without.
    pub fn from_env(env: Option<&str>) -> Result<Self, LiveError> {
        Self::new(subtrack_dds::resolve_domain_id(None, env).map_err(LiveError::Domain)?)
    }

    /// The ROS 2 domain joined.
    pub fn domain_id(&self) -> u16 {
        self.node.domain_id()
    }

    /// Creates the publisher of `topic` (type `ros_type`, `pkg/msg/T`) if it is new:
    /// done before the first message, so discovery can match it in time.
    pub fn advertise(&mut self, topic: &str, ros_type: &str) -> Result<(), LiveError> {
        if !self.pubs.contains_key(topic) {
            let p = self
                .node
                .publisher(topic, ros_type, Qos::SensorData)
                .map_err(|source| LiveError::Dds {
                    input: "publisher",
                    source,
                })?;
            self.pubs.insert(topic.to_owned(), p);
        }
        Ok(())
    }

    /// Publishes one CDR message on `topic` (advertised first when new), DDS source
    /// time `stamp_ns` when given.
    pub fn publish(
        &mut self,
        topic: &str,
        ros_type: &str,
        cdr: &[u8],
        stamp_ns: Option<u64>,
    ) -> Result<(), LiveError> {
        self.advertise(topic, ros_type)?;
        match self.pubs.get(topic) {
            Some(p) => p.publish(cdr, stamp_ns).map_err(|source| LiveError::Dds {
                input: "publisher",
                source,
            }),
            None => Ok(()),
        }
    }

    /// Waits until every advertised topic has a matched reader, or `timeout` passes;
    /// returns the topics still unmatched (empty: all matched).
    pub fn wait_matched(&self, timeout: Duration) -> Vec<String> {
        let end = Instant::now() + timeout;
        loop {
            let missing: Vec<String> = self
                .pubs
                .iter()
                .filter(|(_, p)| p.matched() == 0)
                .map(|(t, _)| t.clone())
                .collect();
            if missing.is_empty() || Instant::now() >= end {
                return missing;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}
