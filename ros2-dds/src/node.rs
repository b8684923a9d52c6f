//! One DDS participant on a ROS 2 domain, opening raw subscriptions and publishers.

use crate::names::{RosTopic, RosType};
use crate::{DdsError, Qos, RawPublisher, RawSubscription};
use ros2_client::dds::rustdds::{
    DomainParticipant, Publisher, QosPolicies, QosPolicyBuilder, Subscriber, Topic,
};
use ros2_client::dds::{Context, ContextOptions};

/// The largest domain id: DDS maps domain d to UDP ports 7400 + 250·d + …, which must
/// stay below 65536 (ROS 2 documents the same bound).
pub const MAX_DOMAIN_ID: u16 = 232;

/// The domain to join: the configured id if given, else `ROS_DOMAIN_ID` (its text,
/// passed in by the caller), else 0 — ROS 2's own rule, with the config taking
/// precedence because it names this robot.
pub fn resolve_domain_id(configured: Option<u16>, env: Option<&str>) -> Result<u16, DdsError> {
    let (value, origin) = match (configured, env) {
        (Some(d), _) => (d.to_string(), "the configuration"),
        (None, Some(e)) if !e.trim().is_empty() => (e.trim().to_owned(), "ROS_DOMAIN_ID"),
        _ => return Ok(0),
    };
    match value.parse::<u16>() {
        Ok(d) if d <= MAX_DOMAIN_ID => Ok(d),
        _ => Err(DdsError::BadDomain {
            value,
            origin: origin.into(),
        }),
    }
}

/// A DDS participant on one ROS 2 domain (the ros2-client context behind it).
pub struct DdsNode {
    context: Context,
    participant: DomainParticipant,
    subscriber: Subscriber,
    publisher: Publisher,
}

fn create_err<E>(what: &'static str, topic: Option<&RosTopic>) -> impl FnOnce(E) -> DdsError
where
    E: std::error::Error + Send + Sync + 'static,
{
    move |e| DdsError::Create {
        what,
        topic: topic.map(|t| t.ros().to_owned()),
        source: Box::new(e),
    }
}

impl DdsNode {
    /// Joins ROS 2 domain `domain_id` (see [`resolve_domain_id`]).
    pub fn new(domain_id: u16) -> Result<Self, DdsError> {
        if domain_id > MAX_DOMAIN_ID {
            return Err(DdsError::BadDomain {
                value: domain_id.to_string(),
                origin: "the caller".into(),
            });
        }
        let context = Context::with_options(ContextOptions::new().domain_id(domain_id))
            .map_err(create_err("participant", None))?;
        let participant = context.domain_participant();
        let group = QosPolicyBuilder::new().build();
        let subscriber = participant
            .create_subscriber(&group)
            .map_err(create_err("subscriber", None))?;
        let publisher = participant
            .create_publisher(&group)
            .map_err(create_err("publisher", None))?;
        Ok(Self {
            context,
            participant,
            subscriber,
            publisher,
        })
    }

    /// The domain this node joined.
    pub fn domain_id(&self) -> u16 {
        self.context.domain_id()
    }

    fn topic(&self, t: &RosTopic, ty: &RosType, qos: Qos) -> Result<Topic, DdsError> {
        self.context
            .create_topic(t.dds().to_owned(), ty.type_name(), &qos.profile())
            .map_err(create_err("topic", Some(t)))
    }

    /// Subscribes to ROS 2 topic `topic` (absolute name) of type `ros_type`
    /// (`package/msg/Type`), matched with `qos`.
    pub fn subscribe(
        &self,
        topic: &str,
        ros_type: &str,
        qos: Qos,
    ) -> Result<RawSubscription, DdsError> {
        let t = RosTopic::new(topic)?;
        let ty = RosType::new(ros_type)?;
        let dds_topic = self.topic(&t, &ty, qos)?;
        let policies = QosPolicies::from(&qos.profile());
        let reader = self
            .subscriber
            .create_simple_datareader_no_key(&dds_topic, Some(policies))
            .map_err(create_err("reader", Some(&t)))?;
        RawSubscription::new(t, reader)
    }

    /// A publisher of ROS 2 topic `topic` of type `ros_type`, offering `qos`.
    pub fn publisher(
        &self,
        topic: &str,
        ros_type: &str,
        qos: Qos,
    ) -> Result<RawPublisher, DdsError> {
        let t = RosTopic::new(topic)?;
        let ty = RosType::new(ros_type)?;
        let dds_topic = self.topic(&t, &ty, qos)?;
        let policies = QosPolicies::from(&qos.profile());
        let writer = self
            .publisher
            .create_datawriter_no_key(&dds_topic, Some(policies))
            .map_err(create_err("writer", Some(&t)))?;
        Ok(RawPublisher::new(t, writer))
    }

    /// The DDS type names of the writers discovery has found on `topic` (a ROS name),
    /// ours included: tells "nobody publishes it" from "a publisher of another type".
    pub fn writers_on(&self, topic: &RosTopic) -> Vec<String> {
        self.participant
            .discovered_writers()
            .into_iter()
            .filter(|w| w.publication_topic_data.topic_name == topic.dds())
            .map(|w| w.publication_topic_data.type_name)
            .collect()
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn the_config_wins_over_ros_domain_id_which_wins_over_zero() {
        assert_eq!(resolve_domain_id(None, None).unwrap(), 0);
        assert_eq!(resolve_domain_id(None, Some("")).unwrap(), 0);
        assert_eq!(resolve_domain_id(None, Some("42")).unwrap(), 42);
        assert_eq!(resolve_domain_id(Some(7), Some("42")).unwrap(), 7);
        for bad in ["233", "-1", "x"] {
            let e = resolve_domain_id(None, Some(bad)).unwrap_err();
            assert!(e.to_string().contains("ROS_DOMAIN_ID"), "{e}");
        }
        assert!(resolve_domain_id(Some(500), None).is_err());
    }
}
