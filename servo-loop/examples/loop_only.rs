use common::config::Scenario;
fn main() {
    let name = std::env::args().nth(1).unwrap_or_else(|| "paper-adaptive".into());
    let s = Scenario::builtin(&name).unwrap();
    let mut best = f64::MAX;
    for _ in 0..40 {
        let mut ol = servo_loop::sim::OfflineLoop::new(&s, 10);
        best = best.min(ol.run() / s.steps() as f64 * 1e9);
    }
    println!("{name}: whole loop best {best:.1} ns/step");
}
