//! A RAPID task is a set of modules: targets declared in one module are moved to in another,
//! through whole-value assignments (`CurrentPick := PickPositions{i}`) and arrays initialised
//! from names (`PickPositions{60} := [Position00, …]`).
//!
//! [`link`] passes every move's usage (instruction, tool, work object) on to the robtarget
//! literals it reaches, across the modules of one task, with RAPID's scoping: a name resolves
//! to its declaration in the module (routine data, then module data, `LOCAL` included); a name a
//! module does not declare resolves to the global (not `LOCAL`) module-level declaration of
//! another module of the task. Usages flow from an assigned variable to the right-hand side,
//! and from an array to the data its elements are initialised from. The graph is walked to a
//! fixed point, so chains of assignments are followed (and cycles end).

use super::extract::{Caseless, NameHasher};
use super::model::{Program, Scope, Unresolved, Usage};
use std::collections::{HashMap, HashSet, VecDeque};
use std::hash::BuildHasherDefault;

/// What [`link`] did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LinkReport {
    /// Usages added to robtarget literals.
    pub usages_added: usize,
    /// Names used by moves that no module of the task declares (module, name, line).
    pub undeclared: Vec<(String, String, usize)>,
}

/// A declaration: (module index, declaration index).
type Node = (usize, usize);

/// Links the modules of one task (see the module docs): afterwards every robtarget literal
/// carries the usages of the moves that reach it, directly or through other data.
pub fn link(programs: &mut [Program]) -> LinkReport {
    // One module without data links: a move's usage can reach no literal but its own target's
    // (there are no edges to follow, and no other module to hand a name on to), so what is
    // left is the report of the undeclared names. (The general walk below gives the same: on
    // a 50 MB module it inserted 282k names and a pool of every usage, and added nothing.)
    if let [p] = programs
        && p.data_links().is_empty()
    {
        return LinkReport {
            usages_added: 0,
            undeclared: undeclared_in_one(p),
        };
    }
    link_all(programs)
}

/// [`link`] by walking the task's declarations, data links and usages.
fn link_all(programs: &mut [Program]) -> LinkReport {
    let mut report = LinkReport::default();
    // Declarations are numbered densely: module m's declaration d is `first[m] + d`, so the
    // per-declaration sets below are vectors (no hashing per target, no rehashing).
    let mut first = Vec::with_capacity(programs.len());
    let mut nodes = 0;
    for p in programs.iter() {
        first.push(nodes);
        nodes += p.declarations().len();
    }
    let node = |(m, d): Node| first[m] + d;
    // Every usage once, in a pool; the sets below hold indices into it, so that a usage that
    // reaches 10^5 literals (a move through an array of names) is not compared 10^5 times
    // with each of the others (quadratic) nor copied into every set.
    let usages: usize = programs
        .iter()
        .map(|p| {
            p.robtargets().iter().map(|t| t.usages.len()).sum::<usize>()
                + p.declaration_usages().len()
                + p.unresolved_usages().count()
        })
        .sum();
    let mut pool = UsagePool::with_capacity(usages);
    // Usages each declaration receives from outside its own literals.
    let mut incoming: Vec<Vec<u32>> = vec![Vec::new(); nodes];
    // The modules' unresolved usages: those handed on to another module's declaration move
    // into the pool (and at the end onto the targets), so a task's moves are held once, not
    // twice; the rest go back. `met` keeps, per module, the declarations the handed-on ones
    // reached, in order (for the propagation's start order below).
    let mut unresolved: Vec<Unresolved> = programs
        .iter_mut()
        .map(|p| std::mem::take(&mut p.unresolved))
        .collect();
    let mut reached: Vec<Vec<Node>> = Vec::with_capacity(programs.len());
    {
        let programs: &[Program] = programs;
        // Global names of the task: module-level, not LOCAL (borrowed, compared ignoring case).
        // (The value is the module index and the declaration index, 4 bytes each: the map
        // holds every module-level declaration of the task.)
        let mut global: HashMap<Caseless<'_>, (u32, u32), BuildHasherDefault<NameHasher>> =
            HashMap::default();
        for (m, p) in programs.iter().enumerate() {
            for (d, decl) in p.declarations().iter().enumerate() {
                if decl.routine.is_none() && decl.scope != Scope::Local {
                    global
                        .entry(Caseless(decl.name.as_bytes()))
                        .or_insert((m as u32, d as u32));
                }
            }
        }
        let resolve = |m: usize, decl: Option<usize>, name: &str| -> Option<Node> {
            match decl {
                Some(d) => Some((m, d)),
                None => global
                    .get(&Caseless(name.as_bytes()))
                    .map(|&(m, d)| (m as usize, d as usize)),
            }
        };
        // Usages each declaration has (its literals' own, plus incoming), for propagation.
        let mut has: Vec<IdSet> = std::iter::repeat_with(IdSet::default).take(nodes).collect();
        let mut edges: HashMap<usize, Vec<usize>, NodeHash> = HashMap::default();
        for (m, p) in programs.iter().enumerate() {
            for t in p.robtargets() {
                if let Some(d) = t.declaration {
                    let e = &mut has[node((m, d))];
                    for u in &t.usages {
                        if u.role.is_motion() {
                            e.insert(pool.id(u));
                        }
                    }
                }
            }
            for (d, u) in p.declaration_usages() {
                let id = pool.id(u);
                has[node((m, *d))].insert(id);
            }
            let Unresolved { names, usages } = std::mem::take(&mut unresolved[m]);
            let mut kept = Unresolved::default();
            let mut met = Vec::new();
            let mut start = 0;
            for (end, u) in usages {
                let name = names.get(start..end).unwrap_or_default();
                start = end;
                if !u.role.is_motion() {
                    kept.push(name, u);
                    continue;
                }
                match resolve(m, None, name) {
                    Some(n) if n.0 != m => {
                        met.push(n);
                        let id = pool.id_owned(u);
                        let n = node(n);
                        if has[n].insert(id) {
                            incoming[n].push(id);
                        }
                    }
                    Some(_) => kept.push(name, u),
                    None => {
                        report
                            .undeclared
                            .push((p.file().to_string(), name.to_string(), u.line()));
                        kept.push(name, u);
                    }
                }
            }
            kept.shrink_to_fit();
            unresolved[m] = kept;
            reached.push(met);
            for l in p.data_links() {
                if let (Some(a), Some(b)) = (
                    resolve(m, l.from_decl, &l.from),
                    resolve(m, l.to_decl, &l.to),
                ) && a != b
                {
                    edges.entry(node(a)).or_default().push(node(b));
                }
            }
        }
        // Propagate along the edges to a fixed point (only nodes with edges pass usages on).
        // The order the propagation starts in orders the usages a literal receives; it is
        // that of the hash set of the declarations met above, in the order met (what this
        // function used to iterate), rebuilt only when there are edges.
        let mut start: Vec<usize> = Vec::new();
        if !edges.is_empty() {
            let mut met: HashSet<Node, NodeHash> = HashSet::default();
            for (m, p) in programs.iter().enumerate() {
                met.extend(
                    p.robtargets()
                        .iter()
                        .filter_map(|t| t.declaration)
                        .map(|d| (m, d)),
                );
                met.extend(p.declaration_usages().iter().map(|(d, _)| (m, *d)));
                met.extend(reached[m].iter().copied());
            }
            start.extend(met.into_iter().map(node).filter(|k| edges.contains_key(k)));
        }
        drop(global);
        let mut queued = vec![false; nodes];
        for &a in &start {
            queued[a] = true;
        }
        let mut queue: VecDeque<usize> = start.into();
        while let Some(a) = queue.pop_front() {
            queued[a] = false;
            let Some(targets) = edges.get(&a) else {
                continue;
            };
            let from = has[a].order.clone();
            for &b in targets {
                let mut changed = false;
                for &u in &from {
                    if has[b].insert(u) {
                        incoming[b].push(u);
                        changed = true;
                    }
                }
                if changed && !queued[b] {
                    queued[b] = true;
                    queue.push_back(b);
                }
            }
        }
    }
    drop(reached);
    for (p, u) in programs.iter_mut().zip(unresolved) {
        p.unresolved = u;
    }
    // Hand the incoming usages to the literals of each declaration.
    for (m, p) in programs.iter_mut().enumerate() {
        let mut adds: Vec<(usize, u32)> = Vec::new();
        for (i, t) in p.robtargets().iter().enumerate() {
            let Some(incoming) = t
                .declaration
                .map(|d| &incoming[node((m, d))])
                .filter(|v| !v.is_empty())
            else {
                continue;
            };
            let mut own = IdSet::default();
            for id in t.usages.iter().filter_map(|u| pool.get(u)) {
                own.insert(id);
            }
            adds.extend(
                incoming
                    .iter()
                    .filter(|&&u| !own.contains(u))
                    .map(|&u| (i, u)),
            );
        }
        report.usages_added += adds.len();
        for (i, u) in adds {
            p.add_usage(i, pool.usages[u as usize].clone());
        }
    }
    report
}

/// [`LinkReport::undeclared`] of a task of one module, `p`: its moves' names that no global
/// module-level declaration of it has (those the parser left unresolved; as [`link`] finds
/// them, in the same order).
fn undeclared_in_one(p: &Program) -> Vec<(String, String, usize)> {
    let mut moves = p
        .unresolved_usages()
        .filter(|(_, u)| u.role.is_motion())
        .peekable();
    if moves.peek().is_none() {
        return Vec::new();
    }
    let global: HashSet<Caseless<'_>, BuildHasherDefault<NameHasher>> = p
        .declarations()
        .iter()
        .filter(|d| d.routine.is_none() && d.scope != Scope::Local)
        .map(|d| Caseless(d.name.as_bytes()))
        .collect();
    moves
        .filter(|(name, _)| !global.contains(&Caseless(name.as_bytes())))
        .map(|(name, u)| (p.file().to_string(), name.to_string(), u.line()))
        .collect()
}

/// Two usages are the same one when they come from the same instruction statement (line,
/// span, text) and the target has the same role in it.
fn same_usage(a: &Usage, b: &Usage) -> bool {
    a.line() == b.line()
        && a.span() == b.span()
        && a.role == b.role
        && a.instruction() == b.instruction()
        && a.tool() == b.tool()
        && a.wobj() == b.wobj()
        && a.via() == b.via()
        && a.conf_off_line() == b.conf_off_line()
}

/// A usage's statement and role as [`UsagePool`]'s key: line, span start and end, role. The
/// numbers are those of one source, which is below 4 GiB ([`super::model::MAX_SOURCE_BYTES`]);
/// 16 bytes instead of 32, in a map with an entry per usage of the task.
type Key = (u32, u32, u32, super::model::TargetRole);

fn key(u: &Usage) -> Key {
    (
        u.line() as u32,
        u.span().start as u32,
        u.span().end as u32,
        u.role,
    )
}

/// No next id in [`UsagePool::next`].
const NONE: u32 = u32::MAX;

/// Every distinct usage of the task once.
struct UsagePool {
    usages: Vec<Usage>,
    /// (line, span, role) → the first usage id with that statement and role ([`key`]).
    ids: HashMap<Key, u32, NodeHash>,
    /// Id → the next id with the same (line, span, role) but other texts ([`NONE`]: none).
    next: Vec<u32>,
}

impl UsagePool {
    /// A pool with room for `n` usages.
    fn with_capacity(n: usize) -> UsagePool {
        UsagePool {
            usages: Vec::with_capacity(n),
            ids: HashMap::with_capacity_and_hasher(n, NodeHash::default()),
            next: Vec::with_capacity(n),
        }
    }

    /// The id of a usage the pool holds (a copy is kept when it is new).
    fn id(&mut self, u: &Usage) -> u32 {
        match self.slot(u) {
            Ok(i) => i,
            Err(n) => {
                self.usages.push(u.clone());
                self.next.push(NONE);
                n
            }
        }
    }

    /// [`UsagePool::id`] of a usage given away: kept when it is new, dropped otherwise.
    fn id_owned(&mut self, u: Usage) -> u32 {
        match self.slot(&u) {
            Ok(i) => i,
            Err(n) => {
                self.usages.push(u);
                self.next.push(NONE);
                n
            }
        }
    }

    /// `Ok(id)` of the same usage in the pool, or `Err(id)` that `u` gets: linked in, the
    /// caller pushes it.
    fn slot(&mut self, u: &Usage) -> Result<u32, u32> {
        let n = self.usages.len() as u32;
        match self.ids.entry(key(u)) {
            std::collections::hash_map::Entry::Vacant(e) => {
                e.insert(n);
            }
            std::collections::hash_map::Entry::Occupied(e) => {
                let mut i = *e.get();
                loop {
                    if same_usage(&self.usages[i as usize], u) {
                        return Ok(i);
                    }
                    match self.next[i as usize] {
                        NONE => break,
                        j => i = j,
                    }
                }
                self.next[i as usize] = n;
            }
        }
        Err(n)
    }

    fn get(&self, u: &Usage) -> Option<u32> {
        let mut i = *self.ids.get(&key(u))?;
        loop {
            if same_usage(&self.usages[i as usize], u) {
                return Some(i);
            }
            match self.next[i as usize] {
                NONE => return None,
                j => i = j,
            }
        }
    }
}

/// Usage ids in the order they arrived, without repeats. Most declarations receive one or two
/// usages: those are found by a scan; the hash set is built only past a few.
#[derive(Default)]
struct IdSet {
    order: Vec<u32>,
    /// Boxed: one `IdSet` per declaration of the task, and few of them need it (8 bytes
    /// instead of a 32-byte empty set in each).
    #[allow(clippy::box_collection)]
    set: Option<Box<HashSet<u32, NodeHash>>>,
}

impl IdSet {
    fn contains(&self, id: u32) -> bool {
        match &self.set {
            Some(set) => set.contains(&id),
            None => self.order.contains(&id),
        }
    }

    fn insert(&mut self, id: u32) -> bool {
        let new = match &mut self.set {
            Some(set) => set.insert(id),
            None if self.order.len() < 16 => !self.order.contains(&id),
            None => {
                let mut set: HashSet<u32, NodeHash> = self.order.iter().copied().collect();
                let new = set.insert(id);
                self.set = Some(Box::new(set));
                new
            }
        };
        if new {
            self.order.push(id);
        }
        new
    }
}

/// A multiply-rotate hash (FxHash) for the integer keys of [`link`]'s maps: declaration
/// nodes and usage ids come from this process, so no hash flooding to defend against.
#[derive(Default, Clone, Copy)]
struct Fx(u64);

impl std::hash::Hasher for Fx {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.write_u64(u64::from(b));
        }
    }
    fn write_u32(&mut self, v: u32) {
        self.write_u64(u64::from(v));
    }
    fn write_usize(&mut self, v: usize) {
        self.write_u64(v as u64);
    }
    fn write_u64(&mut self, v: u64) {
        self.0 = (self.0.rotate_left(5) ^ v).wrapping_mul(0x51_7c_c1_b7_27_22_0a_95);
    }
}

type NodeHash = std::hash::BuildHasherDefault<Fx>;

#[cfg(test)]
mod tests {
    use super::*;

    /// `link` and the general walk give the same report and leave the same program.
    fn both_ways(name: &str, src: &[u8]) -> usize {
        let parse = || super::super::parse_lenient(name, src.to_vec()).0;
        let (mut fast, mut walked) = ([parse()], [parse()]);
        let (a, b) = (link(&mut fast), link_all(&mut walked));
        assert_eq!(a, b, "{name}");
        assert_eq!(
            format!("{:?}", fast[0]),
            format!("{:?}", walked[0]),
            "{name}"
        );
        a.undeclared.len()
    }

    #[test]
    fn one_module_without_data_links_links_as_the_walk_does() {
        let rt = "[[1,2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]]";
        let cases = [
            // Undeclared names, one declared LOCAL or in a routine only (still undeclared for
            // the task), one in another case, one declared at module level after its move.
            "MODULE m\r\nLOCAL CONST robtarget l := RT;\r\nPROC a()\r\nVAR robtarget r := RT;\r\nMoveL r, v, z, t;\r\nMoveL l, v, z, t;\r\nMoveL Q, v, z, t;\r\nENDPROC\r\nPROC b()\r\nMoveL r, v, z, t;\r\nMoveL nowhere, v, z, t;\r\nSearchL \\Stop, di1, s, nowhere, v100, tool0;\r\nENDPROC\r\nCONST robtarget q := RT;\r\nENDMODULE",
            "MODULE m\r\nPROC a()\r\nMoveL p1, v, z, t;\r\nMoveJ Offs(p2, 1, 2, 3), v, z, t;\r\nENDPROC\r\nENDMODULE",
            "MODULE m\r\nCONST robtarget p := RT;\r\nPROC a()\r\nMoveL p, v, z, t;\r\nENDPROC\r\nENDMODULE",
        ];
        let mut undeclared = 0;
        for (k, c) in cases.iter().enumerate() {
            undeclared += both_ways(&format!("case{k}.mod"), c.replace("RT", rt).as_bytes());
        }
        // r from b, nowhere twice (the second as SearchL's to-point), p1, and p2 in Offs.
        assert_eq!(undeclared, 5);
        let Some(files) = super::super::corpus_files() else {
            return;
        };
        for (name, src) in files {
            both_ways(&name, &src);
        }
    }
}
