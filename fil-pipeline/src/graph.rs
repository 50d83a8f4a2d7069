//! The stage graph: which stage feeds which, checked for cycles, missing deps and clashing outs,
//! in a deterministic topological order; printable as Mermaid or DOT.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::Path;

use crate::bail;
use crate::error::Result;

use crate::spec::Pipeline;

/// Edges between the stages of a [`Pipeline`] (indices into `pipeline.stages`).
#[derive(Debug, Clone)]
pub struct Graph {
    /// `upstream[i]`: stages whose outs stage `i` reads (sorted, unique).
    pub upstream: Vec<Vec<usize>>,
    /// `downstream[i]`: stages that read an out of stage `i` (sorted, unique).
    pub downstream: Vec<Vec<usize>>,
    /// A topological order; among stages ready at the same time, the smaller index (name) first.
    pub order: Vec<usize>,
    /// `height[i]`: the number of stages on the longest chain from stage `i` down to a stage
    /// nothing reads (1 for such a stage). The runner starts the ready stage of greatest height
    /// first, so a long chain is not left waiting behind stages that finish nothing downstream.
    pub height: Vec<usize>,
}

/// True when `path` lies strictly inside folder `dir` (both normalized).
fn inside(path: &str, dir: &str) -> bool {
    path.len() > dir.len() && path.starts_with(dir) && path.as_bytes()[dir.len()] == b'/'
}

impl Graph {
    /// Builds the graph, failing before anything runs on: an out declared twice or inside another
    /// out, a dep that is neither an existing path nor some stage's out, and dependency cycles.
    pub fn build(pipeline: &Pipeline) -> Result<Graph> {
        let stages = &pipeline.stages;
        let file = pipeline.path.display();

        // out path -> producing stage
        let mut producers: BTreeMap<&str, usize> = BTreeMap::new();
        for (i, stage) in stages.iter().enumerate() {
            for out in &stage.outs {
                if let Some(&j) = producers.get(out.as_str()) {
                    bail!(
                        "{file}: out `{out}` is declared by both stage `{}` and stage `{}`",
                        stages[j].name,
                        stage.name
                    );
                }
                producers.insert(out, i);
            }
        }
        for (&out, &i) in &producers {
            for (&other, &j) in &producers {
                if inside(other, out) {
                    bail!(
                        "{file}: out `{other}` (stage `{}`) lies inside out `{out}` (stage `{}`)",
                        stages[j].name,
                        stages[i].name
                    );
                }
            }
        }

        let mut upstream: Vec<BTreeSet<usize>> = vec![BTreeSet::new(); stages.len()];
        let mut missing = Vec::new();
        for (i, stage) in stages.iter().enumerate() {
            for dep in &stage.deps {
                let mut found = false;
                for (&out, &j) in &producers {
                    // The dep is the out, lies inside an out folder, or is a folder holding outs.
                    if out == dep || inside(dep, out) || inside(out, dep) {
                        found = true;
                        if j == i {
                            bail!(
                                "{file}: dependency cycle: stage `{}` reads its own out `{out}`",
                                stage.name
                            );
                        }
                        upstream[i].insert(j);
                    }
                }
                if !found && !exists(&pipeline.dir, dep) {
                    missing.push(format!("`{dep}` (stage `{}`)", stage.name));
                }
            }
        }
        if !missing.is_empty() {
            bail!(
                "{file}: missing deps, neither existing files nor outs of any stage: {}",
                missing.join(", ")
            );
        }

        let upstream: Vec<Vec<usize>> = upstream
            .into_iter()
            .map(|s| s.into_iter().collect())
            .collect();
        let mut downstream = vec![Vec::new(); stages.len()];
        for (i, ups) in upstream.iter().enumerate() {
            for &u in ups {
                downstream[u].push(i);
            }
        }

        // Kahn's algorithm, smallest ready index first.
        let mut indegree: Vec<usize> = upstream.iter().map(Vec::len).collect();
        let mut ready: BTreeSet<usize> = (0..stages.len()).filter(|&i| indegree[i] == 0).collect();
        let mut order = Vec::with_capacity(stages.len());
        while let Some(i) = ready.pop_first() {
            order.push(i);
            for &d in &downstream[i] {
                indegree[d] -= 1;
                if indegree[d] == 0 {
                    ready.insert(d);
                }
            }
        }
        if order.len() != stages.len() {
            let cycle = find_cycle(&upstream, &indegree);
            let names: Vec<&str> = cycle.iter().map(|&i| stages[i].name.as_str()).collect();
            bail!("{file}: dependency cycle: {}", names.join(" -> "));
        }
        let mut height = vec![1usize; stages.len()];
        for &i in order.iter().rev() {
            height[i] = 1 + downstream[i].iter().map(|&d| height[d]).max().unwrap_or(0);
        }
        Ok(Graph {
            upstream,
            downstream,
            order,
            height,
        })
    }

    /// Every stage that (transitively) reads an out of stage `i`, excluding `i`.
    pub fn descendants(&self, i: usize) -> BTreeSet<usize> {
        let mut seen = BTreeSet::new();
        let mut stack = vec![i];
        while let Some(n) = stack.pop() {
            for &d in &self.downstream[n] {
                if seen.insert(d) {
                    stack.push(d);
                }
            }
        }
        seen
    }

    /// The graph as a Mermaid flowchart.
    pub fn to_mermaid(&self, pipeline: &Pipeline) -> String {
        let mut s = String::from("flowchart TD\n");
        for (i, stage) in pipeline.stages.iter().enumerate() {
            let label = stage.name.replace('"', "#quot;");
            let _ = writeln!(s, "    n{i}[\"{label}\"]");
        }
        for (i, downs) in self.downstream.iter().enumerate() {
            for d in downs {
                let _ = writeln!(s, "    n{i} --> n{d}");
            }
        }
        s
    }

    /// The graph in Graphviz DOT.
    pub fn to_dot(&self, pipeline: &Pipeline) -> String {
        let quote = |n: &str| format!("\"{}\"", n.replace('\\', "\\\\").replace('"', "\\\""));
        let mut s = String::from("digraph pipeline {\n    node [shape=box];\n");
        for stage in &pipeline.stages {
            let _ = writeln!(s, "    {};", quote(&stage.name));
        }
        for (i, downs) in self.downstream.iter().enumerate() {
            for &d in downs {
                let from = quote(&pipeline.stages[i].name);
                let to = quote(&pipeline.stages[d].name);
                let _ = writeln!(s, "    {from} -> {to};");
            }
        }
        s.push_str("}\n");
        s
    }
}

fn exists(dir: &Path, path: &str) -> bool {
    dir.join(path).exists()
}

/// A cycle among the stages Kahn's algorithm could not order (those with `indegree > 0`), as a
/// path `a, b, ..., a` in data-flow direction.
fn find_cycle(upstream: &[Vec<usize>], indegree: &[usize]) -> Vec<usize> {
    let Some(start) = (0..indegree.len()).find(|&i| indegree[i] > 0) else {
        return Vec::new();
    };
    // Walk upstream among unordered stages until a stage repeats; every such stage has an
    // unordered upstream, so the walk never gets stuck.
    let mut path = vec![start];
    let mut pos: BTreeMap<usize, usize> = BTreeMap::from([(start, 0)]);
    let mut cur = start;
    loop {
        let Some(&next) = upstream[cur].iter().find(|&&u| indegree[u] > 0) else {
            return path;
        };
        if let Some(&p) = pos.get(&next) {
            let mut cycle: Vec<usize> = path[p..].to_vec();
            cycle.push(next);
            cycle.reverse();
            return cycle;
        }
        pos.insert(next, path.len());
        path.push(next);
        cur = next;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spec::parse;

    fn build(text: &str) -> Result<(Pipeline, Graph)> {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("input.txt"), "x").unwrap();
        let p = parse(
            &dir.path().join("p.toml"),
            text,
            &[],
            None,
            Path::new("fil"),
        )?;
        let g = Graph::build(&p)?;
        Ok((p, g))
    }

    fn names(p: &Pipeline, idx: &[usize]) -> Vec<String> {
        idx.iter().map(|&i| p.stages[i].name.clone()).collect()
    }

    #[test]
    fn orders_topologically() {
        // Names are chosen so that name order is not a topological order.
        let (p, g) = build(
            r#"
            [stages.a_last]
            cmd = ["cat", "m.txt"]
            deps = ["m.txt", "dir/z.txt"]
            [stages.b_mid]
            cmd = ["cp", "z.txt", "m.txt"]
            deps = ["z.txt"]
            outs = ["m.txt"]
            [stages.c_dir]
            cmd = ["mkdir", "dir"]
            outs = ["dir"]
            [stages.z_first]
            cmd = ["cp", "input.txt", "z.txt"]
            deps = ["input.txt"]
            outs = ["z.txt"]
            "#,
        )
        .unwrap();
        assert_eq!(names(&p, &g.order), ["c_dir", "z_first", "b_mid", "a_last"]);
        assert_eq!(names(&p, &g.upstream[0]), ["b_mid", "c_dir"]);
        let desc: Vec<usize> = g.descendants(3).into_iter().collect();
        assert_eq!(names(&p, &desc), ["a_last", "b_mid"]);
        assert!(g.to_mermaid(&p).contains("n3 --> n1"));
        assert!(g.to_dot(&p).contains("\"z_first\" -> \"b_mid\";"));
    }

    #[test]
    fn cycles_are_errors() {
        let err = build(
            r#"
            [stages.a]
            cmd = ["true"]
            deps = ["c.txt"]
            outs = ["a.txt"]
            [stages.b]
            cmd = ["true"]
            deps = ["a.txt"]
            outs = ["b.txt"]
            [stages.c]
            cmd = ["true"]
            deps = ["b.txt"]
            outs = ["c.txt"]
            "#,
        )
        .unwrap_err();
        let msg = format!("{err:#}");
        assert!(msg.contains("dependency cycle: a -> b -> c -> a"), "{msg}");
        let err =
            build("[stages.a]\ncmd = [\"true\"]\ndeps = [\"o/x\"]\nouts = [\"o\"]\n").unwrap_err();
        assert!(format!("{err:#}").contains("reads its own out"));
    }

    #[test]
    fn missing_deps_and_clashing_outs_are_errors() {
        let err = build("[stages.a]\ncmd = [\"true\"]\ndeps = [\"input.txt\", \"nope.txt\"]\n")
            .unwrap_err();
        let msg = format!("{err:#}");
        assert!(
            msg.contains("missing deps") && msg.contains("`nope.txt` (stage `a`)"),
            "{msg}"
        );
        let err = build(
            "[stages.a]\ncmd = [\"true\"]\nouts = [\"o.txt\"]\n[stages.b]\ncmd = [\"true\"]\nouts = [\"./o.txt\"]\n",
        )
        .unwrap_err();
        assert!(format!("{err:#}").contains("declared by both stage `a` and stage `b`"));
        let err = build(
            "[stages.a]\ncmd = [\"true\"]\nouts = [\"o\"]\n[stages.b]\ncmd = [\"true\"]\nouts = [\"o/p\"]\n",
        )
        .unwrap_err();
        assert!(format!("{err:#}").contains("lies inside out `o`"));
    }
}
