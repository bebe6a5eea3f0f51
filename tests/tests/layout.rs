//! A peer that speaks another sample layout is refused at connect time with one line naming
//! both versions and exit code 2. The "peer" is made here: the state service created with the
//! servo-loop QoS and type but another `servo.layout_version` attribute.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))] // tests may unwrap and expect: a panic is the failure report

use common::sample::{StateSample, LAYOUT_VERSION};
use common::service::{
    HISTORY_SIZE, LAYOUT_VERSION_KEY, MAX_NODES, MAX_PUBLISHERS, MAX_SUBSCRIBERS,
    SUBSCRIBER_MAX_BORROWED_SAMPLES, SUBSCRIBER_MAX_BUFFER_SIZE,
};
use iceoryx2::prelude::*;
use iceoryx2::service::attribute::{AttributeKey, AttributeSpecifier, AttributeValue};
use servo_tests::{run, temp_dir, unique_prefix, RUN_LIMIT};

#[test]
fn each_process_refuses_a_service_of_another_layout_version() {
    let dir = temp_dir("layout");
    let prefix = unique_prefix("layout");
    let other = LAYOUT_VERSION + 98;
    let node = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .unwrap();
    let name: ServiceName = format!("{prefix}/x/state").as_str().try_into().unwrap();
    let attrs = AttributeSpecifier::new()
        .define(
            &AttributeKey::try_from(LAYOUT_VERSION_KEY).unwrap(),
            &AttributeValue::try_from(other.to_string().as_str()).unwrap(),
        )
        .unwrap();
    let _service = node
        .service_builder(&name)
        .publish_subscribe::<StateSample>()
        .max_publishers(MAX_PUBLISHERS)
        .max_subscribers(MAX_SUBSCRIBERS)
        .subscriber_max_buffer_size(SUBSCRIBER_MAX_BUFFER_SIZE)
        .subscriber_max_borrowed_samples(SUBSCRIBER_MAX_BORROWED_SAMPLES)
        .history_size(HISTORY_SIZE)
        .enable_safe_overflow(true)
        .max_nodes(MAX_NODES)
        .create_with_attributes(&attrs)
        .unwrap();
    let out = dir.join("out");
    for (name, extra) in
        [("plant-sim", vec![]), ("controller", vec![]), ("monitor", vec!["--out", out.to_str().unwrap()])]
    {
        let args = [&["--scenario", "paper-adaptive", "--prefix", &prefix][..], &extra].concat();
        let (status, err) = run(name, &args, &dir, RUN_LIMIT);
        assert_eq!(status.code(), Some(2), "{name}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{name}: one line: {err}");
        assert!(
            err.contains(&format!("speaks {LAYOUT_VERSION}"))
                && err.contains(&format!("created with {other}")),
            "{name}: names both versions: {err}"
        );
    }
}
