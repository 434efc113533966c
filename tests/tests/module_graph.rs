//! No crate's modules may import each other in a circle.
//!
//! For every target (library and binaries) of every workspace member, this builds the module
//! tree from the sources (`mod x;` files and inline `mod x { ... }` blocks, `#[cfg(test)]`
//! modules included) and an edge A -> B for every path in module A that names module B: `use`
//! trees (grouped, renamed, glob) and paths inside code (expressions, types, patterns, trait
//! bounds, and the bodies of macros that parse as expressions or statements). Paths are
//! resolved through `crate::`, `super::`, `self::`, a child module's name, and names that a
//! `use` brought into scope. A module naming its own ancestor is not an edge: a child may use
//! its parent's items.
//!
//! A circle is looked for among the children of each module, with each child standing for its
//! whole subtree: `plant::world -> tether::model` and `tether -> plant::state` make the circle
//! `plant -> tether -> plant`. Every circle of the fine-grained graph shows up this way too.
//!
//! What it cannot see: macro bodies that do not parse as expressions or statements
//! (`macro_rules!` definitions, most item-position macros), names inside format strings
//! (`"{crate_var}"` captures), attribute arguments and strings (`#[serde(with = "...")]`),
//! modules a macro generates, and `cfg` (every branch counts).

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use syn::punctuated::Punctuated;
use syn::visit::Visit;

/// A module's path from its crate root; the root is the empty path.
type ModPath = Vec<String>;

fn show(m: &[String]) -> String {
    if m.is_empty() {
        "crate".to_string()
    } else {
        m.join("::")
    }
}

/// One `use` leaf, flattened: `use a::{b as c, d::*}` gives `a::b as c` and `a::d::*`.
#[derive(Debug, Clone)]
struct UseLeaf {
    segments: Vec<String>,
    /// The name it binds (`None` for a glob or `_`).
    alias: Option<String>,
    glob: bool,
}

/// What pass one learns of a module before any name is resolved.
#[derive(Debug, Default)]
struct RawModule {
    uses: Vec<UseLeaf>,
    /// Paths of two or more segments met in code (one segment cannot name a module there).
    paths: Vec<Vec<String>>,
}

/// A target's module tree and its edges.
#[derive(Debug, Default)]
struct ModuleGraph {
    modules: BTreeMap<ModPath, RawModule>,
    /// A -> B with one path that shows it.
    edges: BTreeMap<(ModPath, ModPath), String>,
    /// `mod x;` declarations whose file was not found.
    missing: Vec<String>,
}

/// Reads a source file; `None` when there is none. Lets the self-tests use strings.
type Reader<'a> = &'a dyn Fn(&Path) -> Option<String>;

/// Collects the paths of one module's items (not of its child modules).
#[derive(Default)]
struct Collector {
    raw: RawModule,
}

fn flatten_use(tree: &syn::UseTree, prefix: &mut Vec<String>, out: &mut Vec<UseLeaf>) {
    match tree {
        syn::UseTree::Path(p) => {
            prefix.push(p.ident.to_string());
            flatten_use(&p.tree, prefix, out);
            prefix.pop();
        }
        syn::UseTree::Name(n) => {
            let name = n.ident.to_string();
            let mut segments = prefix.clone();
            // `use a::{self}` binds `a` itself.
            if name != "self" || segments.is_empty() {
                segments.push(name.clone());
            }
            let alias = segments.last().cloned();
            out.push(UseLeaf {
                segments,
                alias,
                glob: false,
            });
        }
        syn::UseTree::Rename(r) => {
            let name = r.ident.to_string();
            let mut segments = prefix.clone();
            if name != "self" || segments.is_empty() {
                segments.push(name);
            }
            let alias = Some(r.rename.to_string()).filter(|a| a != "_");
            out.push(UseLeaf {
                segments,
                alias,
                glob: false,
            });
        }
        syn::UseTree::Glob(_) => out.push(UseLeaf {
            segments: prefix.clone(),
            alias: None,
            glob: true,
        }),
        syn::UseTree::Group(g) => {
            for t in &g.items {
                flatten_use(t, prefix, out);
            }
        }
    }
}

impl<'ast> Visit<'ast> for Collector {
    // Child modules are walked by `walk_items`; a `mod` inside a function body is skipped.
    fn visit_item_mod(&mut self, _: &'ast syn::ItemMod) {}

    fn visit_item_use(&mut self, u: &'ast syn::ItemUse) {
        if u.leading_colon.is_some() {
            return;
        }
        flatten_use(&u.tree, &mut Vec::new(), &mut self.raw.uses);
    }

    // `pub(super)`, `pub(in crate::a)` only ever name ancestors.
    fn visit_visibility(&mut self, _: &'ast syn::Visibility) {}

    fn visit_path(&mut self, p: &'ast syn::Path) {
        if p.leading_colon.is_none() && p.segments.len() >= 2 {
            self.raw
                .paths
                .push(p.segments.iter().map(|s| s.ident.to_string()).collect());
        }
        syn::visit::visit_path(self, p);
    }

    fn visit_macro(&mut self, m: &'ast syn::Macro) {
        self.visit_path(&m.path);
        // `format!`, `assert_eq!`, `vec!` and the like take expressions; a body that parses
        // neither as expressions nor as statements (macro_rules!, item macros) is skipped.
        if let Ok(args) =
            m.parse_body_with(Punctuated::<syn::Expr, syn::Token![,]>::parse_terminated)
        {
            for e in &args {
                self.visit_expr(e);
            }
        } else if let Ok(stmts) = m.parse_body_with(syn::Block::parse_within) {
            for s in &stmts {
                self.visit_stmt(s);
            }
        }
    }
}

/// The value of `#[path = "..."]`, if any.
fn path_attr(attrs: &[syn::Attribute]) -> Option<String> {
    attrs.iter().find_map(|a| match &a.meta {
        syn::Meta::NameValue(nv) if nv.path.is_ident("path") => match &nv.value {
            syn::Expr::Lit(syn::ExprLit {
                lit: syn::Lit::Str(s),
                ..
            }) => Some(s.value()),
            _ => None,
        },
        _ => None,
    })
}

/// Pass one: record `module` (whose items are `items`, whose `mod x;` children live under
/// `child_dir`, in a file in `file_dir`) and everything below it.
fn walk_items(
    graph: &mut ModuleGraph,
    read: Reader<'_>,
    module: &ModPath,
    items: &[syn::Item],
    child_dir: &Path,
    file_dir: &Path,
) -> Result<(), String> {
    let mut collector = Collector::default();
    for item in items {
        match item {
            syn::Item::Mod(m) => {
                let mut child = module.clone();
                child.push(m.ident.to_string());
                let name = m.ident.to_string();
                if let Some((_, inner)) = &m.content {
                    graph.modules.entry(child.clone()).or_default();
                    // Inline: its `mod y;` files sit in `child_dir/name/`.
                    let dir = match path_attr(&m.attrs) {
                        Some(p) => child_dir.join(p),
                        None => child_dir.join(&name),
                    };
                    walk_items(graph, read, &child, inner, &dir, file_dir)?;
                } else {
                    let candidates = match path_attr(&m.attrs) {
                        Some(p) => vec![file_dir.join(p)],
                        None => vec![
                            child_dir.join(format!("{name}.rs")),
                            child_dir.join(&name).join("mod.rs"),
                        ],
                    };
                    let Some((file, text)) = candidates
                        .iter()
                        .find_map(|c| read(c).map(|t| (c.clone(), t)))
                    else {
                        graph.missing.push(format!(
                            "{} (looked for {:?})",
                            show(&child),
                            candidates
                        ));
                        continue;
                    };
                    graph.modules.entry(child.clone()).or_default();
                    walk_file(graph, read, &child, &file, &text, false)?;
                }
            }
            other => collector.visit_item(other),
        }
    }
    let raw = graph.modules.entry(module.clone()).or_default();
    raw.uses.extend(collector.raw.uses);
    raw.paths.extend(collector.raw.paths);
    Ok(())
}

/// Pass one over a whole file. A crate root or a `mod.rs` keeps its children beside it;
/// `foo.rs` keeps them in `foo/`.
fn walk_file(
    graph: &mut ModuleGraph,
    read: Reader<'_>,
    module: &ModPath,
    file: &Path,
    text: &str,
    is_root: bool,
) -> Result<(), String> {
    let parsed = syn::parse_file(text).map_err(|e| format!("{}: {e}", file.display()))?;
    let file_dir = file.parent().unwrap_or(Path::new("")).to_path_buf();
    let mod_rs = is_root || file.file_name().is_some_and(|n| n == "mod.rs");
    let child_dir = if mod_rs {
        file_dir.clone()
    } else {
        let stem = file
            .file_stem()
            .map(|s| s.to_os_string())
            .unwrap_or_default();
        file_dir.join(stem)
    };
    walk_items(graph, read, module, &parsed.items, &child_dir, &file_dir)
}

/// The children of `m` known to the tree.
fn has_child(graph: &ModuleGraph, m: &[String], name: &str) -> bool {
    let mut c = m.to_vec();
    c.push(name.to_string());
    graph.modules.contains_key(&c)
}

/// Names a module can start a path with besides `crate`, `super`, `self` and its children.
#[derive(Default)]
struct Scope {
    /// `use x::y as z;` where `x::y` is a module: `z` -> that module.
    aliases: HashMap<String, ModPath>,
    /// Modules glob-imported with `use x::*;`: their children are in scope.
    globs: Vec<ModPath>,
}

/// The deepest module that `segments`, written in module `from`, names, and whether every
/// segment was a module. `None` when the path does not start inside this crate.
fn resolve(
    graph: &ModuleGraph,
    scope: &Scope,
    from: &[String],
    segments: &[String],
) -> Option<(ModPath, bool)> {
    let first = segments.first()?;
    let (mut base, mut rest): (ModPath, &[String]) = match first.as_str() {
        "crate" => (Vec::new(), &segments[1..]),
        "self" | "super" => (from.to_vec(), segments),
        s if has_child(graph, from, s) => (from.to_vec(), segments),
        s if scope.aliases.contains_key(s) => (scope.aliases[s].clone(), &segments[1..]),
        s => {
            let glob = scope.globs.iter().find(|g| has_child(graph, g, s))?;
            (glob.clone(), segments)
        }
    };
    while let Some(s) = rest.first() {
        match s.as_str() {
            "self" => {}
            "super" => {
                base.pop()?;
            }
            _ => break,
        }
        rest = &rest[1..];
    }
    let mut all = true;
    for s in rest {
        if has_child(graph, &base, s) {
            base.push(s.clone());
        } else {
            all = false;
            break;
        }
    }
    Some((base, all))
}

fn scope_of(graph: &ModuleGraph, m: &ModPath) -> Scope {
    let mut scope = Scope::default();
    let Some(raw) = graph.modules.get(m) else {
        return scope;
    };
    // Twice, so `use super::a; use a::b;` resolves `b` too.
    for _ in 0..2 {
        for u in &raw.uses {
            if let Some((target, true)) = resolve(graph, &scope, m, &u.segments) {
                if u.glob {
                    if !scope.globs.contains(&target) {
                        scope.globs.push(target);
                    }
                } else if let Some(a) = &u.alias {
                    scope.aliases.insert(a.clone(), target);
                }
            }
        }
    }
    scope
}

/// Pass two: every path that names another module, ancestors left out.
fn resolve_edges(graph: &mut ModuleGraph) {
    let mut edges = BTreeMap::new();
    for (m, raw) in &graph.modules {
        let scope = scope_of(graph, m);
        let uses = raw.uses.iter().map(|u| {
            let mut text = format!("use {}", u.segments.join("::"));
            if u.glob {
                text.push_str("::*");
            }
            (&u.segments, text)
        });
        let paths = raw.paths.iter().map(|p| (p, p.join("::")));
        for (segments, text) in uses.chain(paths) {
            let Some((target, _)) = resolve(graph, &scope, m, segments) else {
                continue;
            };
            // Itself, or an ancestor (a prefix of its own path): not an edge.
            if m.starts_with(&target) {
                continue;
            }
            edges.entry((m.clone(), target)).or_insert(text);
        }
    }
    graph.edges = edges;
}

/// Build the module graph of the target whose root file is `root`.
fn build_graph(root: &Path, read: Reader<'_>) -> Result<ModuleGraph, String> {
    let text = read(root).ok_or_else(|| format!("{}: cannot read", root.display()))?;
    let mut graph = ModuleGraph::default();
    graph.modules.insert(Vec::new(), RawModule::default());
    walk_file(&mut graph, read, &Vec::new(), root, &text, true)?;
    resolve_edges(&mut graph);
    Ok(graph)
}

/// One circle among the children of one module, with the edges behind each step.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Circle {
    /// The modules in order; the first is repeated at the end when shown.
    modules: Vec<ModPath>,
    /// For each step, one fine-grained edge and the path that makes it.
    evidence: Vec<String>,
}

impl Circle {
    fn line(&self) -> String {
        let mut s: Vec<String> = self.modules.iter().map(|m| show(m)).collect();
        s.push(show(&self.modules[0]));
        s.join(" -> ")
    }
}

/// Stop listing circles of one group after this many (the group is still reported).
const MAX_CIRCLES_PER_LEVEL: usize = 64;

/// Every elementary circle among siblings, each sibling standing for its subtree.
fn circles(graph: &ModuleGraph) -> Vec<Circle> {
    // level (the common parent) -> (child, child) -> one fine edge behind it.
    let mut levels: BTreeMap<ModPath, BTreeMap<(ModPath, ModPath), String>> = BTreeMap::new();
    for ((a, b), text) in &graph.edges {
        let common = a.iter().zip(b).take_while(|(x, y)| x == y).count();
        // A parent naming its own descendant folds into one subtree at every level.
        if common == a.len() || common == b.len() {
            continue;
        }
        let level = a[..common].to_vec();
        let (ca, cb) = (a[..=common].to_vec(), b[..=common].to_vec());
        levels
            .entry(level)
            .or_default()
            .entry((ca, cb))
            .or_insert_with(|| format!("{} -> {} ({text})", show(a), show(b)));
    }
    let mut found = Vec::new();
    for edges in levels.values() {
        let nodes: Vec<&ModPath> = edges
            .keys()
            .flat_map(|(a, b)| [a, b])
            .collect::<BTreeSet<_>>()
            .into_iter()
            .collect();
        let index = |m: &ModPath| nodes.iter().position(|n| *n == m).unwrap_or(usize::MAX);
        let mut next: Vec<Vec<usize>> = vec![Vec::new(); nodes.len()];
        for (a, b) in edges.keys() {
            next[index(a)].push(index(b));
        }
        // Each circle once, from its smallest node, through larger nodes only.
        let mut level_found = Vec::new();
        for start in 0..nodes.len() {
            let mut stack = vec![start];
            elementary(&next, start, &mut stack, &mut level_found);
        }
        for cycle in level_found.into_iter().take(MAX_CIRCLES_PER_LEVEL) {
            let modules: Vec<ModPath> = cycle.iter().map(|&i| nodes[i].clone()).collect();
            let evidence = (0..modules.len())
                .map(|k| {
                    let pair = (modules[k].clone(), modules[(k + 1) % modules.len()].clone());
                    edges[&pair].clone()
                })
                .collect();
            found.push(Circle { modules, evidence });
        }
    }
    found
}

fn elementary(
    next: &[Vec<usize>],
    start: usize,
    stack: &mut Vec<usize>,
    out: &mut Vec<Vec<usize>>,
) {
    if out.len() > MAX_CIRCLES_PER_LEVEL {
        return;
    }
    let here = *stack.last().unwrap_or(&start);
    for &n in &next[here] {
        if n == start && stack.len() > 1 {
            out.push(stack.clone());
        } else if n > start && !stack.contains(&n) {
            stack.push(n);
            elementary(next, start, stack, out);
            stack.pop();
        }
    }
}

/// A target to check: a label and its root file.
struct Target {
    label: String,
    root: PathBuf,
}

/// The library and binaries of the member at `dir`, as cargo finds them.
fn targets(dir: &Path) -> Vec<Target> {
    let manifest: toml::Table = std::fs::read_to_string(dir.join("Cargo.toml"))
        .ok()
        .and_then(|t| t.parse().ok())
        .unwrap_or_default();
    let package = manifest
        .get("package")
        .and_then(|p| p.get("name"))
        .and_then(|n| n.as_str())
        .map(str::to_string)
        .unwrap_or_else(|| dir.file_name().unwrap_or_default().to_string_lossy().into());
    let mut found = Vec::new();
    let lib = manifest
        .get("lib")
        .and_then(|l| l.get("path"))
        .and_then(|p| p.as_str())
        .unwrap_or("src/lib.rs");
    if dir.join(lib).is_file() {
        found.push(Target {
            label: package.clone(),
            root: dir.join(lib),
        });
    }
    let mut bins: Vec<(String, PathBuf)> = Vec::new();
    for bin in manifest
        .get("bin")
        .and_then(|b| b.as_array())
        .into_iter()
        .flatten()
    {
        let name = bin.get("name").and_then(|n| n.as_str()).unwrap_or(&package);
        let path = bin
            .get("path")
            .and_then(|p| p.as_str())
            .map(|p| dir.join(p))
            .unwrap_or_else(|| dir.join("src/bin").join(format!("{name}.rs")));
        bins.push((name.to_string(), path));
    }
    let mut auto = vec![(package.clone(), dir.join("src/main.rs"))];
    if let Ok(entries) = std::fs::read_dir(dir.join("src/bin")) {
        let mut entries: Vec<PathBuf> = entries.flatten().map(|e| e.path()).collect();
        entries.sort();
        for p in entries {
            let name = p
                .file_stem()
                .unwrap_or_default()
                .to_string_lossy()
                .to_string();
            if p.is_dir() {
                auto.push((name, p.join("main.rs")));
            } else if p.extension().is_some_and(|e| e == "rs") {
                auto.push((name, p));
            }
        }
    }
    for (name, path) in auto {
        if !bins.iter().any(|(_, p)| *p == path) {
            bins.push((name, path));
        }
    }
    for (name, root) in bins {
        if root.is_file() {
            found.push(Target {
                label: format!("{package} (bin {name})"),
                root,
            });
        }
    }
    found
}

fn workspace_root() -> PathBuf {
    let here = Path::new(env!("CARGO_MANIFEST_DIR"));
    here.ancestors()
        .find(|d| {
            std::fs::read_to_string(d.join("Cargo.toml"))
                .is_ok_and(|t| t.lines().any(|l| l.trim() == "[workspace]"))
        })
        .unwrap_or(here)
        .to_path_buf()
}

fn members(root: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(root.join("Cargo.toml")).expect("root Cargo.toml");
    let manifest: toml::Table = text.parse().expect("root Cargo.toml parses");
    manifest["workspace"]["members"]
        .as_array()
        .expect("workspace.members")
        .iter()
        .filter_map(|m| m.as_str().map(str::to_string))
        .collect()
}

fn read_disk(p: &Path) -> Option<String> {
    std::fs::read_to_string(p).ok()
}

#[test]
fn no_crate_has_a_module_circle() {
    let root = workspace_root();
    let mut report = String::new();
    let mut checked = 0;
    for member in members(&root) {
        let dir = root.join(&member);
        if !dir.join("Cargo.toml").is_file() {
            eprintln!("note: member {member} has no Cargo.toml here; skipped");
            continue;
        }
        for target in targets(&dir) {
            let graph = match build_graph(&target.root, &read_disk) {
                Ok(g) => g,
                Err(e) => {
                    let _ = writeln!(report, "{}: cannot parse: {e}", target.label);
                    continue;
                }
            };
            checked += 1;
            for m in &graph.missing {
                eprintln!("note: {}: no file for module {m}", target.label);
            }
            for circle in circles(&graph) {
                let _ = writeln!(report, "{}: {}", target.label, circle.line());
                for e in &circle.evidence {
                    let _ = writeln!(report, "    {e}");
                }
            }
        }
    }
    assert!(checked > 0, "no crate found under {}", root.display());
    assert!(
        report.is_empty(),
        "modules that import each other in a circle:\n{report}"
    );
}

// ---- Self-tests on crates held in strings. ----

/// The circles of an in-memory crate whose files are `(path, text)`, `src/lib.rs` the root.
fn circles_of(files: &[(&str, &str)]) -> Vec<String> {
    let files: HashMap<PathBuf, String> = files
        .iter()
        .map(|(p, t)| (PathBuf::from(p), t.to_string()))
        .collect();
    let read = |p: &Path| files.get(p).cloned();
    let graph = build_graph(Path::new("src/lib.rs"), &read).expect("parses");
    assert!(graph.missing.is_empty(), "missing: {:?}", graph.missing);
    circles(&graph).iter().map(Circle::line).collect()
}

#[test]
fn a_sibling_cycle_through_an_inline_path_is_found() {
    let found = circles_of(&[
        ("src/lib.rs", "pub mod runner;"),
        (
            "src/runner.rs",
            "pub mod formation;\npub mod summary;\npub struct RunError;",
        ),
        (
            "src/runner/formation.rs",
            "pub struct FormationFigures;\n\
             pub fn figures() -> FormationFigures {\n\
                 let _ = super::summary::write(1);\n\
                 FormationFigures\n\
             }",
        ),
        (
            "src/runner/summary.rs",
            "use super::RunError;\n\
             pub fn write(_: u8) -> Result<(), RunError> {\n\
                 let _f: super::formation::FormationFigures = todo_free();\n\
                 Ok(())\n\
             }\n\
             fn todo_free() -> super::formation::FormationFigures { super::formation::figures() }",
        ),
    ]);
    assert_eq!(
        found,
        vec!["runner::formation -> runner::summary -> runner::formation"]
    );
}

#[test]
fn a_child_using_its_parents_items_is_no_cycle() {
    let found = circles_of(&[
        (
            "src/lib.rs",
            "pub mod safety;\n\
             pub struct Gains;\n\
             pub fn run() { let _ = safety::Monitor::new(); }",
        ),
        (
            "src/safety.rs",
            "use crate::Gains;\n\
             use super::*;\n\
             pub struct Monitor(Gains);\n\
             impl Monitor { pub fn new() -> Self { Monitor(crate::Gains) } }\n\
             pub mod limits { pub fn max() -> super::Monitor { super::super::safety::Monitor::new() } }\n\
             #[cfg(test)]\n\
             mod tests {\n\
                 use super::*;\n\
                 #[test] fn t() { let _ = Monitor::new(); let _ = super::limits::max(); }\n\
             }",
        ),
    ]);
    assert!(found.is_empty(), "{found:?}");
}

#[test]
fn a_three_cycle_through_grouped_use_is_found() {
    let found = circles_of(&[
        (
            "src/lib.rs",
            "mod telemetry;\nmod control;\nmod safety;\n\
             mod unrelated { pub fn f() {} }",
        ),
        (
            "src/telemetry.rs",
            "use crate::{control::Law, unrelated::f};\npub struct Frame;",
        ),
        (
            "src/control.rs",
            "use crate::{safety::{Monitor, Limits as L}};\npub struct Law;",
        ),
        (
            "src/safety.rs",
            "pub struct Monitor;\npub struct Limits;\n\
             #[cfg(test)]\nmod tests { use crate::telemetry::Frame; }",
        ),
    ]);
    assert_eq!(found, vec!["control -> safety -> telemetry -> control"]);
}

#[test]
fn paths_inside_macros_and_aliases_are_seen() {
    let found = circles_of(&[
        ("src/lib.rs", "pub mod a;\npub mod b;"),
        (
            "src/a.rs",
            "pub fn f() -> u8 { 1 }\n\
             #[test] fn t() { assert_eq!(crate::b::g(), 2); }",
        ),
        (
            "src/b.rs",
            "use crate::a as other;\npub fn g() -> u8 { other::f() + 1 }",
        ),
    ]);
    assert_eq!(found, vec!["a -> b -> a"]);
}

#[test]
fn subtrees_in_a_circle_are_found_at_the_parents_level() {
    let found = circles_of(&[
        ("src/lib.rs", "pub mod plant;\npub mod tether;"),
        ("src/plant/mod.rs", "pub mod world;\npub mod state;"),
        ("src/plant/world.rs", "use crate::tether::model::Tether;"),
        ("src/plant/state.rs", "pub struct State;"),
        (
            "src/tether/mod.rs",
            "pub mod model { pub struct Tether; }\n\
             pub fn f(_: &crate::plant::state::State) {}",
        ),
    ]);
    assert_eq!(found, vec!["plant -> tether -> plant"]);
}
