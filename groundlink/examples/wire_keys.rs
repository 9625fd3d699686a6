//! What a vehicle and its ground station say over zenoh, without opening a network: the key
//! expressions of one vehicle's tree (`<prefix>/<vehicle>/…`), how a station reads a key it
//! receives back, and one ground command encoded to its JSON wire form and decoded again, with
//! the refusal of a message that has a field this version does not know.
//!
//! `cargo run -p groundlink --example wire_keys`

use groundlink::keys::{DEFAULT_PREFIX, Parsed, Topic, alive_key, key, parse};
use groundlink::unix_ms;
use groundlink::wire::{CommandKind, CommandMsg, ZENOH_WIRE_VERSION};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let vehicle = "uav1";
    println!(
        "keys of {vehicle} under prefix {DEFAULT_PREFIX:?} (wire version {ZENOH_WIRE_VERSION}):"
    );
    for topic in Topic::FROM_VEHICLE {
        println!(
            "  vehicle -> ground  {:<18} {:?}",
            key(DEFAULT_PREFIX, vehicle, topic),
            topic.congestion_control()
        );
    }
    println!(
        "  ground -> vehicle  {}",
        key(DEFAULT_PREFIX, vehicle, Topic::Command)
    );
    println!(
        "  catch-up query     {}",
        key(DEFAULT_PREFIX, vehicle, Topic::State)
    );
    println!(
        "  liveliness         {}",
        alive_key(DEFAULT_PREFIX, vehicle, "planner")
    );

    // A station subscribed to `sar/*/…` learns vehicle and topic from the key.
    for k in [
        "sar/uav2/status",
        "sar/uav2/alive/camera",
        "sar/uav2/nonsense",
        "other/uav2/status",
    ] {
        match parse(DEFAULT_PREFIX, k) {
            Some(Parsed::Topic { vehicle, topic }) => println!("{k}: topic {topic:?} of {vehicle}"),
            Some(Parsed::Alive { vehicle, stage }) => {
                println!("{k}: stage {stage} of {vehicle} is alive")
            }
            None => println!("{k}: not a vehicle's key"),
        }
    }

    // A ground command: JSON on the wire, the same struct on both sides.
    let command = CommandMsg {
        id: 7,
        kind: CommandKind::Reject,
        look: Some(12),
        cell: Some(2983),
        prior: None,
        issued_unix_ms: unix_ms(),
        from: Some("example".into()),
    };
    let json = serde_json::to_string(&command)?;
    println!(
        "put {} <- {json}",
        key(DEFAULT_PREFIX, vehicle, Topic::Command)
    );
    let back: CommandMsg = serde_json::from_str(&json)?;
    println!(
        "decoded: {:?} of look {:?}, round trip equal: {}",
        back.kind,
        back.look,
        back == command
    );
    if back != command {
        return Err("the command changed on the way".into());
    }

    // Commands refuse fields they do not know, rather than silently ignoring them.
    let unknown = json.replacen('{', "{\"urgent\":true,", 1);
    match serde_json::from_str::<CommandMsg>(&unknown) {
        Ok(_) => return Err("a command with an unknown field was accepted".into()),
        Err(e) => println!("refused: {e}"),
    }
    Ok(())
}
