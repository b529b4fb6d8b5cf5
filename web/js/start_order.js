// The label page's start order: random, agreement (a start state another labeller labelled and you
// have not) or active (the start where the newest model is least sure). The body fields
// POST /api/executions takes for it, and how the chosen start is described to the labeller.

export function orderFields(order) {
  return order && order !== "random" ? { order } : {};
}

export function describeOffer(offer) {
  if (!offer) return "";
  if (offer.order === "agreement") {
    return `agreement: a start state ${offer.labelled_by.join(", ")} labelled (execution #${offer.shared_from_execution}); label it your way`;
  }
  if (offer.order === "active") {
    return `least sure of ${offer.pool.length} starts for model #${offer.model_id}: Q-margin ${offer.q_margin.toFixed(3)} (chosen in ${offer.seconds.toFixed(1)} s)`;
  }
  return "";
}
