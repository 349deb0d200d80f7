//! `partpose merge`: the outputs of a sharded `estimate` (`--shard I/N` for every I) joined into
//! one results CSV, JSONL and config ([`batch::merge_shards`]).

use crate::pipeline::batch;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// The joined results CSV; its `<stem>.jsonl` and `<stem>.config.json` go beside it.
    #[arg(long)]
    out: PathBuf,
    /// Every shard's results CSV (their JSONL and config beside them).
    #[arg(required = true)]
    shards: Vec<PathBuf>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let m = batch::merge_shards(&args.shards, &args.out)?;
    println!(
        "merged {} shard(s): {} pairs, {} ok, {} failed; wrote {}",
        m.shards,
        m.pairs,
        m.ok,
        m.failed,
        args.out.display()
    );
    Ok(())
}
