//! `tandem scenarios`: the built-in scenarios, one line each.

use anyhow::Result;
use tandem_sim::scenario::Scenario;

pub fn run() -> Result<()> {
    for name in Scenario::built_in_names() {
        let s = Scenario::built_in(name).expect("built-in scenarios parse");
        println!("{name:18} {}", s.description);
    }
    Ok(())
}
