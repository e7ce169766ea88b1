//! The node's parameter services (`rcl_interfaces`: `~/get_parameters`, `~/get_parameter_types`,
//! `~/set_parameters`, `~/set_parameters_atomically`, `~/list_parameters`,
//! `~/describe_parameters`), which `ros2 param` and rqt_reconfigure call.
//!
//! ros2-client serves them too, but its `describe_parameters` gives a name and a type only.
//! Served here, the descriptors carry what [`crate::params::describe_parameter`] says of each
//! parameter — a description, the constraints, the numeric range — and `read_only` for the
//! start-up parameters of an unmanaged node (a managed node takes them while unconfigured).
//! The values and their changes stay ros2-client's: each request goes through
//! [`Node::get_parameter`] and [`Node::set_parameter`], so the node's validator and set action
//! (and `/parameter_events`) apply to every change as before.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use ros2_client::parameters::{NumericRange, ParameterDescriptor};
use ros2_client::rcl_interfaces::{
    DescribeParametersRequest, DescribeParametersResponse, GetParameterTypesRequest,
    GetParameterTypesResponse, GetParametersRequest, GetParametersResponse, ListParametersRequest,
    ListParametersResponse, ListParametersResult, SetParametersAtomicallyResponse,
    SetParametersRequest, SetParametersResponse,
};
use ros2_client::service::Server;
use ros2_client::{Node, Parameter, ParameterValue};

use crate::node::{NodeError, is_process_parameter, server};
use crate::params::{NodeNames, ParamRange, describe_parameter, is_runtime_parameter};

/// The six servers.
pub(crate) struct ParameterServices {
    get: Server<GetParametersRequest, GetParametersResponse>,
    get_types: Server<GetParameterTypesRequest, GetParameterTypesResponse>,
    set: Server<SetParametersRequest, SetParametersResponse>,
    set_atomically: Server<SetParametersRequest, SetParametersAtomicallyResponse>,
    list: Server<ListParametersRequest, ListParametersResponse>,
    describe: Server<DescribeParametersRequest, DescribeParametersResponse>,
    /// A managed node: its start-up parameters can be set (while unconfigured), so none is
    /// read-only.
    managed: bool,
    /// Whether a batch of changes would all be taken, together (each as the node's validator
    /// checks it, then the checks across parameters on the result): what
    /// `set_parameters_atomically` asks before it sets any.
    batch_check: BatchCheck,
    /// Set while a batch that `batch_check` passed is being set: the node's validator then
    /// leaves out the checks across parameters, which an intermediate state may fail (two
    /// topics swapping names) though the whole batch passes them.
    batch_applying: Arc<AtomicBool>,
}

/// See [`ParameterServices`]'s `batch_check`.
pub(crate) type BatchCheck = Box<dyn Fn(&[Parameter]) -> Result<(), String> + Send>;

impl ParameterServices {
    /// Creates the servers under the node's name.
    pub(crate) fn new(
        node: &mut Node,
        names: &NodeNames,
        managed: bool,
        batch_check: BatchCheck,
        batch_applying: Arc<AtomicBool>,
    ) -> Result<Self, NodeError> {
        let ty = |t: &'static str| ("rcl_interfaces", t);
        Ok(Self {
            get: server(node, names, "get_parameters", ty("GetParameters"))?,
            get_types: server(node, names, "get_parameter_types", ty("GetParameterTypes"))?,
            set: server(node, names, "set_parameters", ty("SetParameters"))?,
            set_atomically: server(
                node,
                names,
                "set_parameters_atomically",
                ty("SetParametersAtomically"),
            )?,
            list: server(node, names, "list_parameters", ty("ListParameters"))?,
            describe: server(node, names, "describe_parameters", ty("DescribeParameters"))?,
            managed,
            batch_check,
            batch_applying,
        })
    }

    /// Answers every request waiting.
    pub(crate) fn serve(&self, node: &Node) {
        let value = |name: &str| node.get_parameter(name).unwrap_or(ParameterValue::NotSet);
        while let Ok(Some((id, r))) = self.get.receive_request() {
            let values = r.names.iter().map(|n| value(n).into()).collect();
            answer(&self.get, id, GetParametersResponse { values });
        }
        while let Ok(Some((id, r))) = self.get_types.receive_request() {
            let values = r
                .names
                .iter()
                .map(|n| ParameterValue::to_parameter_type_raw(&value(n)))
                .collect();
            answer(&self.get_types, id, GetParameterTypesResponse { values });
        }
        while let Ok(Some((id, r))) = self.set.receive_request() {
            let results = r
                .parameter
                .into_iter()
                .map(|p| {
                    let Parameter { name, value } = Parameter::from(p);
                    let value = as_declared(node.get_parameter(&name).as_ref(), value);
                    node.set_parameter(&name, value).into()
                })
                .collect();
            answer(&self.set, id, SetParametersResponse { results });
        }
        while let Ok(Some((id, r))) = self.set_atomically.receive_request() {
            let params: Vec<Parameter> = (r.parameter.into_iter().map(Parameter::from))
                .map(|Parameter { name, value }| Parameter {
                    value: as_declared(node.get_parameter(&name).as_ref(), value),
                    name,
                })
                .collect();
            // Checked as a whole first, as rclcpp does: a batch refused sets nothing, so
            // `/parameter_events` shows no change (before, each was set, then set back).
            let result = (self.batch_check)(&params)
                .and_then(|()| {
                    self.batch_applying.store(true, Ordering::SeqCst);
                    let set = set_all_or_none(node, &params);
                    self.batch_applying.store(false, Ordering::SeqCst);
                    set
                })
                .into();
            answer(
                &self.set_atomically,
                id,
                SetParametersAtomicallyResponse { result },
            );
        }
        while let Ok(Some((id, r))) = self.list.receive_request() {
            let result = list(&node.list_parameters(), &r.prefixes, r.depth);
            answer(&self.list, id, ListParametersResponse { result });
        }
        while let Ok(Some((id, r))) = self.describe.receive_request() {
            let values = r
                .names
                .iter()
                .map(|n| descriptor(n, node.get_parameter(n).as_ref(), self.managed).into())
                .collect();
            answer(&self.describe, id, DescribeParametersResponse { values });
        }
    }
}

/// `value` as the type the parameter is declared with, where it means the same: ros2-client
/// refuses any change of type before the node's validator sees it, and `ros2 param set`
/// types a value by how it is written, so without this a user could not give `0` for a double
/// (`diagnostics.period 0`), `[1, 2, 3]` (integers) or `[0.8, 1, 0.3]` (mixed, sent as a
/// string) for a double array, nor clear one with `[]` (sent as an empty bool array) — the
/// values a parameter file takes. Anything else is left as given, for the node to refuse.
pub(crate) fn as_declared(
    declared: Option<&ParameterValue>,
    value: ParameterValue,
) -> ParameterValue {
    use ParameterValue as V;
    match (declared, value) {
        (Some(V::Double(_)), V::Integer(i)) => V::Double(i as f64),
        (Some(V::DoubleArray(_)), V::IntegerArray(v)) => {
            V::DoubleArray(v.into_iter().map(|i| i as f64).collect())
        }
        (Some(V::DoubleArray(_)), V::BooleanArray(v)) if v.is_empty() => V::DoubleArray(Vec::new()),
        (Some(V::DoubleArray(_)), V::StringArray(v)) if v.is_empty() => V::DoubleArray(Vec::new()),
        (Some(V::DoubleArray(_)), V::ByteArray(v)) if v.is_empty() => V::DoubleArray(Vec::new()),
        (Some(V::DoubleArray(_)), V::String(s)) => match serde_yaml::from_str::<Vec<f64>>(&s) {
            Ok(v) => V::DoubleArray(v),
            Err(_) => V::String(s),
        },
        (_, value) => value,
    }
}

fn answer<Q, A>(server: &Server<Q, A>, id: ros2_client::RmwRequestId, response: A)
where
    Q: ros2_client::Message + 'static,
    A: ros2_client::Message + Clone + 'static,
{
    if let Err(e) = server.send_response(id, response) {
        tracing::warn!("cannot answer a parameter request: {e:?}");
    }
}

/// `set_parameters_atomically`, once the batch is checked as a whole: each in turn through the
/// node's validator (without the checks across parameters, done on the whole batch); on a
/// refusal there (ros2-client's own: a change of type) the ones already set go back to their
/// values, and the refusal names the parameter.
fn set_all_or_none(node: &Node, params: &[Parameter]) -> Result<(), String> {
    let mut done: Vec<(String, ParameterValue)> = Vec::new();
    for p in params {
        let before = node
            .get_parameter(&p.name)
            .unwrap_or(ParameterValue::NotSet);
        match node.set_parameter(&p.name, p.value.clone()) {
            Ok(()) => done.push((p.name.clone(), before)),
            Err(e) => {
                for (name, value) in done.into_iter().rev() {
                    if let Err(undo) = node.set_parameter(&name, value) {
                        tracing::warn!("cannot restore {name}: {undo}");
                    }
                }
                return Err(format!("{}: {e}", p.name));
            }
        }
    }
    Ok(())
}

/// `list_parameters` as rclcpp answers it: with no `prefixes`, the names with fewer than
/// `depth` dots (`depth` 0: all); else the names equal to a prefix or under `prefix.` within
/// `depth` further levels. `prefixes` of the answer: the listed names' namespaces (up to the
/// last dot), each once. Names sorted.
pub(crate) fn list(names: &[String], prefixes: &[String], depth: u64) -> ListParametersResult {
    let within = |rest: &str| depth == 0 || (rest.matches('.').count() as u64) < depth;
    let mut names: Vec<&String> = names
        .iter()
        .filter(|name| {
            (prefixes.is_empty() && within(name))
                || prefixes.iter().any(|prefix| {
                    *name == prefix
                        || name
                            .strip_prefix(prefix.as_str())
                            .and_then(|rest| rest.strip_prefix('.'))
                            .is_some_and(|rest| within(&format!(".{rest}")))
                })
        })
        .collect();
    names.sort();
    let mut result = ListParametersResult {
        names: Vec::new(),
        prefixes: Vec::new(),
    };
    for name in names {
        if let Some((namespace, _)) = name.rsplit_once('.')
            && !result.prefixes.iter().any(|p| p == namespace)
        {
            result.prefixes.push(namespace.to_string());
        }
        result.names.push(name.clone());
    }
    result
}

/// The descriptor `ros2 param describe` shows: the type of the current value, the description,
/// constraints and range of [`describe_parameter`], read-only for an unmanaged node's start-up
/// parameters and, managed, for those the process reads once. A parameter the node does not declare is described as unknown (`NotSet`).
pub(crate) fn descriptor(
    name: &str,
    value: Option<&ParameterValue>,
    managed: bool,
) -> ParameterDescriptor {
    let Some(value) = value else {
        return ParameterDescriptor::unknown(name);
    };
    let (description, additional_constraints, range) = match describe_parameter(name) {
        Some(info) => (
            info.description.to_string(),
            info.additional_constraints.to_string(),
            match info.range {
                Some(ParamRange::Integer { from, to }) => NumericRange::IntegerRange {
                    from_value: from,
                    to_value: to,
                    step: 0,
                },
                Some(ParamRange::Double { from, to }) => NumericRange::FloatingPointRange {
                    from_value: from,
                    to_value: to,
                    step: 0.0,
                },
                None => NumericRange::NotSpecified,
            },
        ),
        // ros2-client's own (use_sim_time).
        None if name == "use_sim_time" => (
            "accepted and ignored: every output carries its input's stamp".to_string(),
            String::new(),
            NumericRange::NotSpecified,
        ),
        None => (String::new(), String::new(), NumericRange::NotSpecified),
    };
    let start_up = !is_runtime_parameter(name) && name != "use_sim_time";
    // A managed node takes the start-up parameters while unconfigured, except those the
    // process reads once (the lifecycle switch, the bond, the diagnostics publisher).
    let read_only = start_up && (!managed || is_process_parameter(name));
    let description = match (start_up, read_only) {
        (true, true) if managed => format!("{description} (read when the process starts)"),
        (true, true) => format!("{description} (start-up: restart the node with -p to change)"),
        (true, false) => format!("{description} (start-up: set it while unconfigured)"),
        (false, _) => description,
    };
    ParameterDescriptor {
        name: name.to_string(),
        param_type: value.to_parameter_type(),
        description,
        additional_constraints,
        read_only,
        dynamic_typing: false,
        range,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ros2_client::parameters::ParameterType;

    fn names(v: &[&str]) -> Vec<String> {
        v.iter().map(|s| s.to_string()).collect()
    }

    /// A value typed by how `ros2 param set` writes it becomes the declared type where it
    /// means the same (helper-37's review: ros2-client refused each as a change of type, and
    /// `ellipsoid.known_dimensions` could not be cleared with `[]` at all).
    #[test]
    fn values_are_taken_as_the_declared_type() {
        use ParameterValue as V;
        let double = V::Double(1.0);
        let array = V::DoubleArray(vec![0.8, 0.75, 0.32]);
        assert_eq!(as_declared(Some(&double), V::Integer(0)), V::Double(0.0));
        assert_eq!(
            as_declared(Some(&array), V::IntegerArray(vec![1, 2, 3])),
            V::DoubleArray(vec![1.0, 2.0, 3.0])
        );
        for empty in [
            V::BooleanArray(vec![]),
            V::StringArray(vec![]),
            V::ByteArray(vec![]),
        ] {
            assert_eq!(as_declared(Some(&array), empty), V::DoubleArray(vec![]));
        }
        assert_eq!(
            as_declared(Some(&array), V::String("[0.8, 1, 0.3]".into())),
            V::DoubleArray(vec![0.8, 1.0, 0.3])
        );
        // What does not mean the same is left for the node to refuse.
        for (declared, given) in [
            (&array, V::String("big".into())),
            (&array, V::BooleanArray(vec![true])),
            (&double, V::String("1.0".into())),
            (&double, V::Boolean(true)),
        ] {
            assert_eq!(as_declared(Some(declared), given.clone()), given);
        }
        assert_eq!(as_declared(None, V::Integer(3)), V::Integer(3));
        assert_eq!(
            as_declared(Some(&V::Integer(1)), V::Double(2.0)),
            V::Double(2.0)
        );
    }

    /// rclcpp's rules: depth counts dots, prefixes select a subtree.
    #[test]
    fn list_follows_rclcpp() {
        let all = names(&[
            "threads",
            "ellipsoid.rate",
            "image_qos.depth",
            "ellipsoid.enabled",
            "a.b.c",
        ]);
        let r = list(&all, &[], 0);
        assert_eq!(
            r.names,
            names(&[
                "a.b.c",
                "ellipsoid.enabled",
                "ellipsoid.rate",
                "image_qos.depth",
                "threads"
            ])
        );
        assert_eq!(r.prefixes, names(&["a.b", "ellipsoid", "image_qos"]));
        assert_eq!(list(&all, &[], 1).names, names(&["threads"]));
        assert_eq!(
            list(&all, &names(&["ellipsoid"]), 0).names,
            names(&["ellipsoid.enabled", "ellipsoid.rate"])
        );
        // rclcpp counts the dots of the rest with its leading one: ".b.c" is 2 deep.
        assert_eq!(list(&all, &names(&["a"]), 2).names, Vec::<String>::new());
        assert_eq!(list(&all, &names(&["a"]), 3).names, names(&["a.b.c"]));
        assert_eq!(
            list(&all, &names(&["ellipsoid"]), 2).names,
            names(&["ellipsoid.enabled", "ellipsoid.rate"])
        );
        assert_eq!(
            list(&all, &names(&["threads"]), 0).names,
            names(&["threads"])
        );
        assert_eq!(
            list(&all, &names(&["thread"]), 0).names,
            Vec::<String>::new()
        );
    }

    #[test]
    fn descriptors_say_type_description_range_and_read_only() {
        let threads = descriptor("threads", Some(&ParameterValue::Integer(2)), false);
        assert_eq!(threads.param_type, ParameterType::Integer);
        assert!(
            threads
                .description
                .starts_with("ONNX Runtime intra-op threads")
        );
        assert!(
            threads
                .description
                .ends_with("(start-up: restart the node with -p to change)")
        );
        assert!(threads.read_only);
        assert!(matches!(
            threads.range,
            NumericRange::IntegerRange {
                from_value: 0,
                to_value: 1024,
                step: 0
            }
        ));
        // Managed, a start-up parameter can be set while unconfigured: not read-only.
        let managed = descriptor("threads", Some(&ParameterValue::Integer(2)), true);
        assert!(!managed.read_only);
        assert!(
            managed
                .description
                .ends_with("(start-up: set it while unconfigured)")
        );
        // Except what the process reads once, as the node refuses to set it.
        let bond = descriptor(
            "bond_heartbeat_period",
            Some(&ParameterValue::Double(0.1)),
            true,
        );
        assert!(bond.read_only && bond.description.ends_with("(read when the process starts)"));
        let qos = descriptor(
            "diagnostics_qos.depth",
            Some(&ParameterValue::Integer(10)),
            true,
        );
        assert!(qos.read_only);
        // A runtime one.
        let rate = descriptor(
            "ellipsoid.min_confidence",
            Some(&ParameterValue::Double(0.0)),
            false,
        );
        assert!(!rate.read_only && !rate.description.contains("start-up"));
        assert!(
            matches!(rate.range, NumericRange::FloatingPointRange { to_value, .. } if to_value == 1.0)
        );
        let raw: ros2_client::parameters::raw::ParameterDescriptor = rate.into();
        assert_eq!((raw.r#type, raw.floating_point_range.len()), (3, 1));
        // Constraints a range cannot say.
        let period = descriptor(
            "diagnostics.period",
            Some(&ParameterValue::Double(1.0)),
            false,
        );
        assert_eq!(period.additional_constraints, "0 (none) or 0.001–86400 s");
        let depth = descriptor(
            "marker_qos.depth",
            Some(&ParameterValue::Integer(10)),
            false,
        );
        assert!(matches!(
            depth.range,
            NumericRange::IntegerRange {
                from_value: 1,
                to_value: 10_000,
                ..
            }
        ));
        // Not declared: unknown.
        let unknown = descriptor("nope", None, false);
        assert_eq!(unknown.param_type, ParameterType::NotSet);
        let sim = descriptor("use_sim_time", Some(&ParameterValue::Boolean(false)), false);
        assert!(!sim.read_only && sim.description.contains("ignored"));
    }
}
