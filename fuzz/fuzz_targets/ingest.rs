//! The daemon's edge: protobuf decoding and every ingest check, as a Zenoh callback calls
//! them. The first byte picks the key and encoding, the rest is the payload; the queues
//! are drained after each input so that they never fill.
#![no_main]

#[path = "bound.rs"]
mod bound;

use std::sync::{Arc, Mutex, OnceLock};

use cyclomon::service::config::Settings;
use cyclomon::service::ingest::{Ingest, MachineQueue};
use cyclomon::service::metrics::Metrics;
use libfuzzer_sys::fuzz_target;

const SAMPLES: &str = "application/protobuf;cyclomon.v1.SampleBatch";
const PULSES: &str = "application/protobuf;cyclomon.v1.PulseBatch";
const STREAMS: [(&str, &str); 8] = [
    ("cyclomon/drive1/accel/a1", SAMPLES),
    ("cyclomon/drive1/accel/a2", SAMPLES),
    ("cyclomon/drive1/angle", SAMPLES),
    ("cyclomon/drive1/torque", SAMPLES),
    ("cyclomon/drive1/tacho", PULSES),
    ("cyclomon/other/accel/a1", SAMPLES),
    ("cyclomon/drive1/accel/a1", PULSES),
    ("cyclomon/drive1/accel/a1", "application/json"),
];

struct Edge {
    ingest: Arc<Ingest>,
    queues: Mutex<Vec<MachineQueue>>,
}

fn edge() -> &'static Edge {
    static EDGE: OnceLock<Edge> = OnceLock::new();
    EDGE.get_or_init(|| {
        let settings = Settings::defaults().expect("the embedded defaults load");
        let metrics = Arc::new(Metrics::new().expect("metrics"));
        let (ingest, queues) = Ingest::new(&settings, metrics);
        Edge {
            ingest,
            queues: Mutex::new(queues),
        }
    })
}

fuzz_target!(|data: &[u8]| {
    let Some((&first, payload)) = data.split_first() else {
        return;
    };
    let (key, encoding) = STREAMS[usize::from(first) % STREAMS.len()];
    let e = edge();
    let _ = e.ingest.handle(key, encoding, payload);
    for q in e.queues.lock().expect("not poisoned").iter() {
        while q.events.try_recv().is_ok() {}
    }
});
