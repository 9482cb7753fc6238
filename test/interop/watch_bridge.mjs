// A Foxglove WebSocket client that no one here wrote: Foxglove's own @foxglove/ws-protocol
// client over `ws`, decoding with @foxglove/rosmsg2-serialization from the schema each
// channel advertises, as the Foxglove app does. Used by test/test_bridge.py.
//
// node watch_bridge.mjs URL SECONDS [--topics a,b] [--stall-at S --stall-for S] [--late S]
//
// Subscribes to every advertised channel (or the --topics), and prints one JSON document:
// {channels: {topic: schemaName}, messages: {topic: [[receive_ns, decoded], ...]},
//  times: [server time ns, ...], stalled_for_s}. --stall-at/--stall-for stop reading the
// socket for a while (the server's backlog fills); --late connects only after S seconds.
import { parse } from "@foxglove/rosmsg";
import { MessageReader } from "@foxglove/rosmsg2-serialization";
import wsProtocol from "@foxglove/ws-protocol"; // CommonJS: no named exports

import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;

const [url, seconds, ...rest] = process.argv.slice(2);
const option = (name, fallback) => {
  const i = rest.indexOf(name);
  return i >= 0 ? rest[i + 1] : fallback;
};
const wanted = option("--topics", "") ? option("--topics").split(",") : null;
const stallAt = Number(option("--stall-at", "-1"));
const stallFor = Number(option("--stall-for", "0"));
const late = Number(option("--late", "0"));
const SUBPROTOCOL = "foxglove.sdk.v1"; // the SDK's server refuses the older websocket.v1

const sleep = (s) => new Promise((resolve) => setTimeout(resolve, s * 1000));
const plain = (value) =>
  typeof value === "bigint" ? Number(value)
    : ArrayBuffer.isView(value) ? Array.from(value)
      : Array.isArray(value) ? value.map(plain)
        : value && typeof value === "object"
          ? Object.fromEntries(Object.entries(value).map(([k, v]) => [k, plain(v)]))
          : value;

await sleep(late);
const ws = new WebSocket(url, [SUBPROTOCOL]);
const client = new FoxgloveClient({ ws });
const readers = new Map(); // subscription id -> [topic, MessageReader]
const out = { channels: {}, messages: {}, times: [], stalled_for_s: 0 };

client.on("advertise", (channels) => {
  for (const channel of channels) {
    if (wanted && !wanted.includes(channel.topic)) continue;
    out.channels[channel.topic] = channel.schemaName;
    out.messages[channel.topic] = [];
    const reader = new MessageReader(parse(channel.schema, { ros2: true }));
    readers.set(client.subscribe(channel.id), [channel.topic, reader]);
  }
});
client.on("message", ({ subscriptionId, data }) => {
  const [topic, reader] = readers.get(subscriptionId);
  const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
  out.messages[topic].push([Number(process.hrtime.bigint()), plain(reader.readMessage(bytes))]);
});
client.on("time", ({ timestamp }) => out.times.push(Number(timestamp)));
client.on("error", (error) => {
  process.stderr.write(`client error: ${error}\n`);
});

await new Promise((resolve, reject) => {
  ws.once("open", resolve);
  ws.once("error", reject);
});
const started = Date.now();
if (stallAt >= 0) {
  await sleep(stallAt);
  ws.pause(); // stop reading: the server's send buffer and then its backlog fill
  await sleep(stallFor);
  ws.resume();
  out.stalled_for_s = stallFor;
}
await sleep(Math.max(0, Number(seconds) - (Date.now() - started) / 1000));
client.close();
process.stdout.write(JSON.stringify(out));
