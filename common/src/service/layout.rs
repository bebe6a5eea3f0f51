//! The layout-version attribute: iceoryx2 compares only a payload's type name, size and
//! alignment, so every pub/sub service also carries [`LAYOUT_VERSION`], required when it is
//! opened and stamped by whoever creates it; a mismatch names both versions.

use iceoryx2::node::Node;
use iceoryx2::prelude::{ipc, AttributeVerifier, MessagingPattern, Service, ServiceName};
use iceoryx2::service::attribute::{AttributeKey, AttributeValue};

use super::ServiceOpenError;
use crate::sample::LAYOUT_VERSION;

/// Key of the service attribute carrying [`LAYOUT_VERSION`]: iceoryx2 compares only type name,
/// size and alignment, so two builds with reordered fields would otherwise connect.
pub const LAYOUT_VERSION_KEY: &str = "servo.layout_version";

#[allow(clippy::expect_used, reason = "a constant key, checked by the unit tests: cannot fail")]
pub(super) fn layout_key() -> AttributeKey {
    // A constant of 20 ASCII bytes, well within the 64-byte key limit: cannot fail.
    AttributeKey::try_from(LAYOUT_VERSION_KEY).expect("layout version key is a valid attribute key")
}

/// Requires `servo.layout_version = LAYOUT_VERSION`; when `open_or_create` creates the service,
/// iceoryx2 defines the required attributes on it, so the creator stamps its version.
#[allow(clippy::expect_used, reason = "a constant value and one attribute: cannot fail")]
pub(super) fn layout_verifier() -> AttributeVerifier {
    // Decimal u32 (at most 10 bytes, limit 256) and one attribute (limit 8): cannot fail.
    let value = AttributeValue::try_from(LAYOUT_VERSION.to_string().as_str())
        .expect("layout version is a valid attribute value");
    AttributeVerifier::new().require(&layout_key(), &value).expect("one attribute is within iceoryx2's limit")
}

/// The verifier said the attribute does not match: read the service's attributes without
/// opening it, to name the version the other side speaks.
pub(super) fn layout_error(node: &Node<ipc::Service>, name: &ServiceName) -> ServiceOpenError {
    let details = ipc::Service::details(name, node.config(), MessagingPattern::PublishSubscribe);
    let found = details.ok().flatten().and_then(|details| {
        details.static_details.attributes().key_value(&layout_key(), 0).map(|value| value.to_string())
    });
    match found.as_deref().map(str::parse::<u32>) {
        Some(Ok(theirs)) => ServiceOpenError::LayoutVersionMismatch {
            service: name.to_string(),
            ours: LAYOUT_VERSION,
            theirs,
        },
        _ => ServiceOpenError::LayoutVersionMissing {
            service: name.to_string(),
            ours: LAYOUT_VERSION,
            key: LAYOUT_VERSION_KEY,
            found,
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sample::StateSample;
    use crate::service::*;
    use iceoryx2::service::attribute::AttributeValue;

    #[test]
    fn layout_attribute_constants_are_valid() {
        let _ = layout_key();
        let _ = layout_verifier();
    }

    /// A peer that created the service with `version` as its layout attribute (or none).
    fn foreign_state_service(node: &ServoNode, name: &ServiceName, version: Option<&str>) -> StateService {
        let builder = node
            .node()
            .service_builder(name)
            .publish_subscribe::<StateSample>()
            .max_publishers(MAX_PUBLISHERS)
            .max_subscribers(MAX_SUBSCRIBERS)
            .subscriber_max_buffer_size(SUBSCRIBER_MAX_BUFFER_SIZE)
            .history_size(HISTORY_SIZE)
            .enable_safe_overflow(ENABLE_SAFE_OVERFLOW);
        let mut spec = iceoryx2::prelude::AttributeSpecifier::new();
        if let Some(version) = version {
            spec = spec.define(&layout_key(), &AttributeValue::try_from(version).unwrap()).unwrap();
        }
        builder.create_with_attributes(&spec).unwrap()
    }

    #[test]
    fn a_peer_with_another_layout_version_is_refused_naming_both() {
        let names = ServiceNames::new(&unique_prefix("layout"), "x").unwrap();
        let other = ServoNode::create("other-build").unwrap();
        let theirs = LAYOUT_VERSION + 1;
        let _peer = foreign_state_service(&other, names.state(), Some(&theirs.to_string()));
        let node = ServoNode::create("controller").unwrap();
        let err = node.open_services(&names).unwrap_err();
        assert!(
            matches!(err, ServiceOpenError::LayoutVersionMismatch { ours: LAYOUT_VERSION, theirs: t, .. } if t == theirs),
            "{err:?}"
        );
        assert_eq!(
            err.to_string(),
            format!(
                "layout version mismatch on {}: this process speaks {LAYOUT_VERSION}, \
                 the service was created with {theirs}",
                names.state()
            )
        );
    }

    #[test]
    fn a_service_without_layout_version_is_refused() {
        let names = ServiceNames::new(&unique_prefix("nolayout"), "x").unwrap();
        let other = ServoNode::create("other-program").unwrap();
        let _peer = foreign_state_service(&other, names.state(), None);
        let node = ServoNode::create("controller").unwrap();
        let err = node.open_services(&names).unwrap_err();
        assert!(matches!(err, ServiceOpenError::LayoutVersionMissing { found: None, .. }), "{err:?}");
    }
}
