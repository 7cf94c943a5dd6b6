// Test-only: the official Foxglove WebSocket client (@foxglove/ws-protocol's FoxgloveClient,
// over the `ws` package, as its own examples do) subscribes to the given topics of a
// live view and prints one JSON line per event on stdout, for tests/test_live_view.py:
//   {"event":"open","protocol":"foxglove.websocket.v1"}
//   {"event":"advertise","channels":[...]}            (as the server sent them)
//   {"event":"message","topic":"/depth","log_time":"17...","data":{...}}
//   {"event":"done","reason":"enough"|"deadline"|"closed","counts":{...}}
// It stops once every topic has its count (TOPIC=COUNT arguments) or at the deadline.
//
//   node live_client.mjs ws://127.0.0.1:8765 DEADLINE_S /gps/fix=5 /depth=5 /mission/events=0

// The package is CommonJS; Node's ESM loader sees its exports on the default import.
import wsProtocol from "@foxglove/ws-protocol";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;

const [url, deadlineArg, ...wantedArgs] = process.argv.slice(2);
const wanted = new Map(wantedArgs.map((a) => {
  const eq = a.lastIndexOf("=");
  return [a.slice(0, eq), Number(a.slice(eq + 1))];
}));
const counts = Object.fromEntries([...wanted.keys()].map((t) => [t, 0]));
const topicOf = new Map(); // subscription id -> topic
const decoder = new TextDecoder();
const say = (obj) => process.stdout.write(JSON.stringify(obj) + "\n");

// The library's own subprotocol constant: "foxglove.websocket.v1".
const ws = new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
const client = new FoxgloveClient({ ws });
let finished = false;
function finish(reason) {
  if (finished) return;
  finished = true;
  say({ event: "done", reason, counts });
  client.close();
  // Exit once stdout is flushed, even if the close handshake hangs.
  process.stdout.write("", () => process.exit(0));
}
const timer = setTimeout(() => finish("deadline"), Number(deadlineArg) * 1000);
timer.unref();

ws.on("unexpected-response", (_req, res) => {
  let body = "";
  res.on("data", (chunk) => { body += chunk; });
  res.on("end", () => {
    say({ event: "refused", status: res.statusCode, body });
    finish("refused");
  });
});
client.on("open", () => say({ event: "open", protocol: ws.protocol }));
client.on("error", (err) => say({ event: "error", error: String(err && err.message ? err.message : err) }));
client.on("close", () => finish("closed"));
client.on("advertise", (channels) => {
  say({ event: "advertise", channels });
  for (const ch of channels) {
    if (wanted.has(ch.topic)) {
      topicOf.set(client.subscribe(ch.id), ch.topic);
    }
  }
});
client.on("message", ({ subscriptionId, timestamp, data }) => {
  const topic = topicOf.get(subscriptionId);
  if (topic === undefined || finished) return; // nothing after "done" while the socket closes
  const text = decoder.decode(new Uint8Array(data.buffer, data.byteOffset, data.byteLength));
  counts[topic] += 1;
  say({ event: "message", topic, log_time: timestamp.toString(), data: JSON.parse(text) });
  if ([...wanted].every(([t, n]) => counts[t] >= n)) finish("enough");
});
