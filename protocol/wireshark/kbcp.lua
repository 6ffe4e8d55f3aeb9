-- kbcp.lua: Wireshark dissector for KBCP, the kbc-antisway plant <-> controller protocol.
--
-- Follows protocol/SPEC.md (version 1.1; 1.0 sessions are the same without minor and BYE):
--   * UDP datagrams (section 3): 34-byte header (magic "KBCP", version, type, flags,
--     session_id, seq, send_time_ns, body_len), a MessagePack map, and a 16-byte
--     HMAC-SHA256 tag when flags bit 0 is set (section 6).
--   * TCP session frames (section 4): u32 length, flags byte, MessagePack map with a
--     "type" key, optional 16-byte tag. Reassembled with dissect_tcp_pdus.
--
-- Tolerant of later versions (1.1 may add optional fields and messages): every body is
-- decoded by a generic, bounded MessagePack reader; fields SPEC.md names get their own
-- filterable fields (kbcp.state.q, kbcp.hello.model, ...); any other key is shown too,
-- as kbcp.unknown_key with its decoded value, and flagged with expert info.
--
-- Ports are dynamic in our runs, so both transports have heuristic dissectors (UDP: the
-- magic; TCP: a plausible length, flags and a MessagePack map with a "type" key). Fixed
-- ports (preferences, default 47100 session / 47101 data) are also registered.
--
-- HMAC: set the "key" preference (-o kbcp.key:SECRET, or hex:0011...) and every tag is
-- verified (pure-Lua SHA-256: Wireshark 4.0's Lua API has no hash functions).
--
-- Load: tshark -X lua_script:protocol/wireshark/kbcp.lua -r capture.pcapng
-- or copy into ~/.local/lib/wireshark/plugins/ (see README.md beside this file).

local kbcp = Proto("kbcp", "KBCP crane control protocol")

-- ----------------------------------------------------------------- constants (SPEC.md)
local MAGIC = "KBCP"
local HEADER_BYTES = 34
local TAG_BYTES = 16
local MAX_DATAGRAM = 1400
local MAX_FRAME = 65536
local MAX_DOF = 16
local MAX_ACT = 8
local MAX_STRING = 128
local MAX_LIST = 32
local MAX_MAP = 32
local MAX_ARRAY = 32          -- max(MAX_DOF, MAX_LIST), as the reference decoder
local MAX_DEPTH = 8           -- v1 bodies nest 2 deep; room for 1.x, bounded
local MAX_NODES = 2048        -- per body; a 1400 B datagram has far fewer values
local MAX_RATE = 10000.0
local DOMAIN_UDP = "KBCP/1 udp\0"
local DOMAIN_OP = "KBCP/1 op\0"  -- the operator channel's tags (SPEC.md 11.1)
local DOMAIN_TCP = "KBCP/1 tcp\0"

local DGRAM_TYPES = { [1] = "STATE", [2] = "COMMAND", [3] = "OPERATOR", [4] = "STATUS" }  -- 3, 4: SPEC.md 11

local JOINTS = {
    [7] = { "theta0", "d1", "d2", "d3", "theta_w", "theta6", "theta7" },
    [9] = { "theta0", "d1", "d2", "d3", "theta_w", "theta6", "theta7", "theta9", "theta10" },
}
local JOINT_UNITS = { theta0 = "rad", d1 = "m", d2 = "m", d3 = "m", theta_w = "rad", theta6 = "rad",
                      theta7 = "rad", theta9 = "rad", theta10 = "rad" }
local ACTUATORS = { { "tau_a", "N*m" }, { "F_b", "N" }, { "F_c", "N" }, { "F_d", "N" }, { "tau_w", "N*m" } }
local XYZ = { "x", "y", "z" }
local RPY = { "roll", "pitch", "yaw" }

local STATE_FLAG_BITS = { { 0x01, "SAFE_HOLD", "safe_hold" }, { 0x02, "SATURATED", "saturated" },
                          { 0x04, "LATE_COMMAND", "late_command" }, { 0x08, "RUNNING", "running" },
                          { 0x10, "DISTURBANCE", "disturbance" } }
local COMMAND_FLAG_BITS = { { 0x01, "HOLD", "hold" }, { 0x02, "DEADLINE_MISSED", "deadline_missed" } }

-- ----------------------------------------------------------------- message schemas
-- kind: float | uint | str | vec (float array) | strlist
-- check: extra range rule (rate, pos, port, nonzero, oneof); len: exact length; max: max length
-- names: element labels (list, or "joints" / "actuators"); unit; desc (SPEC.md meaning)
local SCHEMAS = {
    STATE = { abbr = "state", fields = {
        { "t", "float", unit = "s", desc = "simulation time of this state" },
        { "q", "vec", max = MAX_DOF, names = "joints", desc = "joint positions" },
        { "qd", "vec", max = MAX_DOF, names = "joints", rate = true, desc = "joint rates" },
        { "f_applied", "vec", max = MAX_ACT, names = "actuators", desc = "efforts actually applied" },
        { "imu_rpy", "vec", len = 3, names = RPY, unit = "rad", desc = "ship roll, pitch, yaw at the IMU" },
        { "imu_rpy_rate", "vec", len = 3, names = RPY, unit = "rad/s", desc = "roll, pitch, yaw rates" },
        { "imu_pos", "vec", len = 3, names = { "surge", "sway", "heave" }, unit = "m", desc = "ship surge, sway, heave" },
        { "imu_vel", "vec", len = 3, names = { "surge", "sway", "heave" }, unit = "m/s", desc = "their rates" },
        { "imu_acc", "vec", len = 3, names = { "surge", "sway", "heave" }, unit = "m/s^2", desc = "their accelerations" },
        { "payload_deck", "vec", len = 3, names = XYZ, unit = "m", desc = "payload centre of mass, deck frame" },
        { "payload_world", "vec", len = 3, names = XYZ, unit = "m", desc = "payload centre of mass, world frame" },
        { "cmd_seq", "uint", opt = true, desc = "seq of the last COMMAND applied" },
        { "cmd_rtt_ns", "uint", opt = true, unit = "ns", desc = "plant-clock round trip of that COMMAND" },
        { "flags", "uint", opt = true, bits = STATE_FLAG_BITS, desc = "state flags" },
    } },
    COMMAND = { abbr = "command", fields = {
        { "u", "vec", max = MAX_ACT, names = "actuators", desc = "actuator efforts requested" },
        { "echo_seq", "uint", desc = "seq of the STATE this answers" },
        { "echo_time_ns", "uint", unit = "ns", desc = "that STATE's send_time_ns" },
        { "recv_time_ns", "uint", unit = "ns", desc = "controller clock when that STATE arrived" },
        { "flags", "uint", opt = true, bits = COMMAND_FLAG_BITS, desc = "command flags" },
    } },
    OPERATOR = { abbr = "operator", fields = {
        { "rate", "vec", len = 3, names = XYZ, unit = "m/s", check = "oprate", desc = "payload rate asked for, deck frame" },
        { "enable", "bool", desc = "dead-man switch held" },
        { "press", "uint", opt = true, desc = "frame-button presses so far" },
        { "frame", "uint", opt = true, check = "frame", desc = "frame of the last press (1 deck, 2 world)" },
        { "tip_override", "float", opt = true, unit = "m/s", check = "oprate", desc = "z_O, the tip's vertical rate" },
    } },
    STATUS = { abbr = "status", fields = {
        { "t", "float", unit = "s", desc = "plant time of the state described" },
        { "payload", "vec", len = 3, names = XYZ, unit = "m", desc = "payload, deck frame" },
        { "target", "vec", len = 3, names = XYZ, unit = "m", desc = "desired payload, deck frame" },
        { "frame", "uint", check = "frame", desc = "frame asked for (1 deck, 2 world)" },
        { "s_wf", "float", check = "unit", desc = "world-frame strength S_WF" },
        { "deadman", "bool", desc = "the dead-man rule zeroes the rate" },
        { "ack_seq", "uint", desc = "last OPERATOR seq applied" },
    } },
    HELLO = { abbr = "hello", fields = {
        { "version", "uint", desc = "protocol version" },
        { "role", "str", desc = "peer role" },
        { "model", "str", desc = "crane model" },
        { "dof_names", "strlist", desc = "degree-of-freedom names" },
        { "command_kind", "str", desc = "command kind" },
        { "rate_hz", "float", check = "rate", unit = "Hz", desc = "controller tick rate" },
        { "software", "str", opt = true, desc = "software" },
        { "minor", "uint", opt = true, desc = "highest minor version spoken (v1.1)" },
    } },
    ACCEPT = { abbr = "accept", fields = {
        { "session_id", "uint", check = "nonzero", hex = true, desc = "session id" },
        { "answers", "str", check = "oneof", values = { HELLO = true, CONFIGURE = true }, desc = "message answered" },
        { "data_port", "uint", check = "port", desc = "plant UDP port for COMMAND" },
        { "state_rate_hz", "float", check = "rate", unit = "Hz", desc = "STATE rate" },
        { "physics_rate_hz", "float", check = "rate", unit = "Hz", desc = "physics rate" },
        { "u_min", "vec", max = MAX_ACT, names = "actuators", desc = "actuator lower limits" },
        { "u_max", "vec", max = MAX_ACT, names = "actuators", desc = "actuator upper limits" },
        { "minor", "uint", opt = true, desc = "session minor version (v1.1)" },
    } },
    REJECT = { abbr = "reject", fields = {
        { "reason", "str", desc = "reason" }, { "detail", "str", opt = true, desc = "detail" },
    } },
    CONFIGURE = { abbr = "configure", fields = {
        { "mode", "str", check = "oneof", values = { nrt = true, srt = true, hrt = true }, desc = "operating mode" },
        { "state_port", "uint", check = "port", desc = "controller UDP port for STATE" },
        { "state_rate_hz", "float", check = "rate", unit = "Hz", desc = "STATE rate" },
        { "command_timeout_s", "float", check = "pos", unit = "s", desc = "command timeout" },
        { "scenario", "str", opt = true, desc = "scenario" },
    } },
    START = { abbr = "start", fields = {} },
    STOP = { abbr = "stop", fields = { { "reason", "str", opt = true, desc = "reason" } } },
    RESET = { abbr = "reset", fields = {} },
    HEARTBEAT = { abbr = "heartbeat", fields = {
        { "counter", "uint", desc = "counter" },
        { "time_ns", "uint", opt = true, unit = "ns", desc = "sender clock" },
    } },
    BYE = { abbr = "bye", fields = { { "reason", "str", opt = true, desc = "reason" } } },  -- v1.1
    ERROR = { abbr = "error", fields = {
        { "reason", "str", desc = "reason" }, { "detail", "str", opt = true, desc = "detail" },
    } },
}

-- ----------------------------------------------------------------- fields
local F = {
    message = ProtoField.string("kbcp.message", "Message", base.ASCII, "STATE, COMMAND or the session frame's type"),
    -- datagram header (SPEC.md 3.1)
    magic = ProtoField.string("kbcp.magic", "Magic"),
    version = ProtoField.uint8("kbcp.version", "Version", base.DEC),
    type = ProtoField.uint8("kbcp.type", "Type", base.DEC, DGRAM_TYPES),
    flags = ProtoField.uint16("kbcp.flags", "Flags", base.HEX),
    flags_tagged = ProtoField.bool("kbcp.flags.tagged", "Tag appended", 16, nil, 0x0001),
    flags_reserved = ProtoField.uint16("kbcp.flags.reserved", "Reserved (must be 0)", base.HEX, nil, 0xfffe),
    session_id = ProtoField.uint64("kbcp.session_id", "Session id", base.HEX),
    seq = ProtoField.uint64("kbcp.seq", "Sequence number", base.DEC),
    send_time_ns = ProtoField.int64("kbcp.send_time_ns", "Send time (sender monotonic, ns)", base.DEC),
    body_len = ProtoField.uint16("kbcp.body_len", "Body length", base.DEC),
    -- session frame (SPEC.md 4.1)
    frame_length = ProtoField.uint32("kbcp.frame.length", "Frame length", base.DEC),
    frame_flags = ProtoField.uint8("kbcp.frame.flags", "Frame flags", base.HEX),
    frame_flags_tagged = ProtoField.bool("kbcp.frame.flags.tagged", "Tag appended", 8, nil, 0x01),
    frame_flags_reserved = ProtoField.uint8("kbcp.frame.flags.reserved", "Reserved (must be 0)", base.HEX, nil, 0xfe),
    frame_type = ProtoField.string("kbcp.frame.type", "type"),
    -- body and tag
    body = ProtoField.bytes("kbcp.body", "Body (MessagePack)"),
    tag = ProtoField.bytes("kbcp.tag", "HMAC-SHA256 tag (16 bytes)"),
    tag_status = ProtoField.string("kbcp.tag.status", "Tag verification"),
    tag_good = ProtoField.bool("kbcp.tag.good", "Tag verified"),
    tag_expected = ProtoField.bytes("kbcp.tag.expected", "Expected tag"),
    -- generic MessagePack values (unknown keys, and known keys of an unexpected type)
    unknown_key = ProtoField.string("kbcp.unknown_key", "Unknown key"),
    key = ProtoField.string("kbcp.key", "Key"),
    v_uint = ProtoField.uint64("kbcp.value.uint", "uint"),
    v_int = ProtoField.int64("kbcp.value.int", "int"),
    v_float = ProtoField.double("kbcp.value.float", "float"),
    v_str = ProtoField.string("kbcp.value.str", "str"),
    v_bool = ProtoField.bool("kbcp.value.bool", "bool"),
    v_nil = ProtoField.none("kbcp.value.nil", "nil"),
    v_map = ProtoField.uint32("kbcp.value.map", "map entries"),
    v_array = ProtoField.uint32("kbcp.value.array", "array elements"),
}

-- one field per (message, key) as SPEC.md names it: kbcp.state.q, kbcp.accept.session_id, ...
local KNOWN = {}     -- KNOWN[msg][key] = spec entry (with .field, .bitfields)
for msg, schema in pairs(SCHEMAS) do
    KNOWN[msg] = {}
    for _, spec in ipairs(schema.fields) do
        local key, kind = spec[1], spec[2]
        local abbr = "kbcp." .. schema.abbr .. "." .. key
        local desc = spec.desc .. (spec.unit and (" (" .. spec.unit .. ")") or "")
        local f
        if kind == "float" or kind == "vec" then
            f = ProtoField.double(abbr, key, desc)
        elseif kind == "uint" then
            f = ProtoField.uint64(abbr, key, spec.hex and base.HEX or base.DEC, nil, nil, desc)
        elseif kind == "bool" then
            f = ProtoField.bool(abbr, key, base.NONE, nil, nil, desc)
        else
            f = ProtoField.string(abbr, key, base.ASCII, desc)
        end
        spec.field = f
        F[abbr] = f
        if spec.bits then
            spec.bitfields = {}
            for i, b in ipairs(spec.bits) do
                local bf = ProtoField.bool(abbr .. "." .. b[3], b[2])
                spec.bitfields[i] = bf
                F[abbr .. "." .. b[3]] = bf
            end
        end
        KNOWN[msg][key] = spec
    end
end
do
    local list = {}
    for _, f in pairs(F) do list[#list + 1] = f end
    kbcp.fields = list
end

-- ----------------------------------------------------------------- expert info
local E = {
    malformed = ProtoExpert.new("kbcp.expert.malformed", "Malformed KBCP message",
        expert.group.MALFORMED, expert.severity.ERROR),
    header = ProtoExpert.new("kbcp.expert.header", "KBCP header field out of range",
        expert.group.PROTOCOL, expert.severity.ERROR),
    missing_field = ProtoExpert.new("kbcp.expert.missing_field", "Required field missing",
        expert.group.PROTOCOL, expert.severity.ERROR),
    unknown_field = ProtoExpert.new("kbcp.expert.unknown_field", "Field not in SPEC.md v1 (a v1 peer rejects it)",
        expert.group.PROTOCOL, expert.severity.WARN),
    unknown_type = ProtoExpert.new("kbcp.expert.unknown_type", "Message type not in SPEC.md v1",
        expert.group.PROTOCOL, expert.severity.WARN),
    bad_value = ProtoExpert.new("kbcp.expert.bad_value", "Field value invalid (type, length, range or non-finite)",
        expert.group.PROTOCOL, expert.severity.ERROR),
    bad_tag = ProtoExpert.new("kbcp.expert.bad_tag", "HMAC tag does not verify",
        expert.group.SECURITY, expert.severity.ERROR),
    missing_tag = ProtoExpert.new("kbcp.expert.missing_tag", "No HMAC tag but a key is configured",
        expert.group.SECURITY, expert.severity.WARN),
    unexpected_value = ProtoExpert.new("kbcp.expert.unexpected_value", "Value not among those SPEC.md lists",
        expert.group.PROTOCOL, expert.severity.WARN),
    duplicate_key = ProtoExpert.new("kbcp.expert.duplicate_key", "Key appears twice in one map",
        expert.group.PROTOCOL, expert.severity.WARN),
}
kbcp.experts = { E.malformed, E.header, E.missing_field, E.unknown_field, E.unknown_type, E.bad_value,
                 E.bad_tag, E.missing_tag, E.duplicate_key, E.unexpected_value }

-- ----------------------------------------------------------------- preferences
local DEFAULT_SESSION_PORT = 47100
local DEFAULT_DATA_PORT = 47101
kbcp.prefs.session_port = Pref.uint("Session port (TCP)", DEFAULT_SESSION_PORT,
    "Fixed TCP port of the plant's session channel (0: none; the heuristic finds others)")
kbcp.prefs.data_port = Pref.uint("Data port (UDP)", DEFAULT_DATA_PORT,
    "Fixed UDP port of the plant's data channel (0: none; the heuristic finds others)")
kbcp.prefs.key = Pref.string("HMAC key", "",
    "Shared key as given to --key (text), or hex:<hex digits>; empty: tags are shown, not verified")

-- ----------------------------------------------------------------- 32-bit operations
-- Lua 5.3+ has native operators (compiled with load() so that 5.2 can parse this file);
-- Lua 5.2 (Wireshark 4.0, 4.2) has bit32; Wireshark also ships "bit" (LuaBitOp, signed results).
local band, bxor, bnot, rshift, rrot
local M32 = 4294967296
if _VERSION ~= "Lua 5.1" and _VERSION ~= "Lua 5.2" then
    band, bxor, bnot, rshift, rrot = load([[
        local function i(x) return math.tointeger(x) end
        return function(a, b) return i(a) & i(b) end,
               function(a, b, c) return i(a) ~ i(b) ~ (c and i(c) or 0) end,
               function(a) return ~i(a) & 0xffffffff end,
               function(a, n) return i(a) >> n end,
               function(a, n) a = i(a); return ((a >> n) | (a << (32 - n))) & 0xffffffff end
    ]])()
elseif bit32 then
    band, bxor, bnot, rshift, rrot = bit32.band, bit32.bxor, bit32.bnot, bit32.rshift, bit32.rrotate
else
    band = function(a, b) return bit.band(a, b) % M32 end
    bxor = function(a, b, c) return (c and bit.bxor(a, b, c) or bit.bxor(a, b)) % M32 end
    bnot = function(a) return bit.bnot(a) % M32 end
    rshift = function(a, n) return bit.rshift(a, n) % M32 end
    rrot = function(a, n) return bit.ror(a, n) % M32 end
end

-- ----------------------------------------------------------------- SHA-256, HMAC (FIPS 180-4, RFC 2104)
local K256 = {
    0x428a2f98, 0x71374491, 0xb5c0fbcf, 0xe9b5dba5, 0x3956c25b, 0x59f111f1, 0x923f82a4, 0xab1c5ed5,
    0xd807aa98, 0x12835b01, 0x243185be, 0x550c7dc3, 0x72be5d74, 0x80deb1fe, 0x9bdc06a7, 0xc19bf174,
    0xe49b69c1, 0xefbe4786, 0x0fc19dc6, 0x240ca1cc, 0x2de92c6f, 0x4a7484aa, 0x5cb0a9dc, 0x76f988da,
    0x983e5152, 0xa831c66d, 0xb00327c8, 0xbf597fc7, 0xc6e00bf3, 0xd5a79147, 0x06ca6351, 0x14292967,
    0x27b70a85, 0x2e1b2138, 0x4d2c6dfc, 0x53380d13, 0x650a7354, 0x766a0abb, 0x81c2c92e, 0x92722c85,
    0xa2bfe8a1, 0xa81a664b, 0xc24b8b70, 0xc76c51a3, 0xd192e819, 0xd6990624, 0xf40e3585, 0x106aa070,
    0x19a4c116, 0x1e376c08, 0x2748774c, 0x34b0bcb5, 0x391c0cb3, 0x4ed8aa4a, 0x5b9cca4f, 0x682e6ff3,
    0x748f82ee, 0x78a5636f, 0x84c87814, 0x8cc70208, 0x90befffa, 0xa4506ceb, 0xbef9a3f7, 0xc67178f2,
}
local H256 = { 0x6a09e667, 0xbb67ae85, 0x3c6ef372, 0xa54ff53a, 0x510e527f, 0x9b05688c, 0x1f83d9ab, 0x5be0cd19 }

local unpack = table.unpack or unpack
local W = {}
local function sha256_block(H, s, i)
    for j = 0, 15 do
        local a, b, c, d = s:byte(i + 4 * j, i + 4 * j + 3)
        W[j] = ((a * 256 + b) * 256 + c) * 256 + d
    end
    for j = 16, 63 do
        local x, y = W[j - 15], W[j - 2]
        local s0 = bxor(rrot(x, 7), rrot(x, 18), rshift(x, 3))
        local s1 = bxor(rrot(y, 17), rrot(y, 19), rshift(y, 10))
        W[j] = (W[j - 16] + s0 + W[j - 7] + s1) % M32
    end
    local a, b, c, d, e, f, g, h = H[1], H[2], H[3], H[4], H[5], H[6], H[7], H[8]
    for j = 0, 63 do
        local S1 = bxor(rrot(e, 6), rrot(e, 11), rrot(e, 25))
        local ch = bxor(band(e, f), band(bnot(e), g))
        local t1 = h + S1 + ch + K256[j + 1] + W[j]
        local S0 = bxor(rrot(a, 2), rrot(a, 13), rrot(a, 22))
        local maj = bxor(band(a, b), band(a, c), band(b, c))
        h, g, f, e, d, c, b, a = g, f, e, (d + t1) % M32, c, b, a, (t1 + S0 + maj) % M32
    end
    H[1], H[2], H[3], H[4] = (H[1] + a) % M32, (H[2] + b) % M32, (H[3] + c) % M32, (H[4] + d) % M32
    H[5], H[6], H[7], H[8] = (H[5] + e) % M32, (H[6] + f) % M32, (H[7] + g) % M32, (H[8] + h) % M32
end

-- digest of (prefix whose state is H0 after `done` bytes) .. msg
local function sha256_from(H0, done, msg)
    local H = { H0[1], H0[2], H0[3], H0[4], H0[5], H0[6], H0[7], H0[8] }
    local total = done + #msg
    local pad = 64 - ((total + 9) % 64)
    if pad == 64 then pad = 0 end
    local bits = total * 8
    local lenbytes = {}
    for k = 8, 1, -1 do lenbytes[k] = string.char(bits % 256); bits = math.floor(bits / 256) end
    local s = msg .. "\128" .. string.rep("\0", pad) .. table.concat(lenbytes)
    for i = 1, #s, 64 do sha256_block(H, s, i) end
    local out = {}
    for k = 1, 8 do
        local v = H[k]
        out[k] = string.char(math.floor(v / 16777216) % 256, math.floor(v / 65536) % 256,
                             math.floor(v / 256) % 256, v % 256)
    end
    return table.concat(out)
end

local function sha256(msg) return sha256_from(H256, 0, msg) end

local function xor_pad(key, byte)
    local t = {}
    for k = 1, 64 do t[k] = string.char(bxor(key:byte(k), byte)) end
    return table.concat(t)
end

-- precomputed inner/outer states for one key (two compressions saved per tag)
local function hmac_keyed(key)
    if #key > 64 then key = sha256(key) end
    key = key .. string.rep("\0", 64 - #key)
    local inner, outer = { unpack(H256) }, { unpack(H256) }
    sha256_block(inner, xor_pad(key, 0x36), 1)
    sha256_block(outer, xor_pad(key, 0x5c), 1)
    return function(msg)
        return sha256_from(outer, 64, sha256_from(inner, 64, msg))
    end
end

local hmac_cache = { pref = nil, fn = nil, err = nil }
local function current_hmac()
    local pref = kbcp.prefs.key or ""
    if pref ~= hmac_cache.pref then
        hmac_cache.pref, hmac_cache.fn, hmac_cache.err = pref, nil, nil
        if pref ~= "" then
            local key = pref
            if pref:sub(1, 4) == "hex:" then
                local hex = pref:sub(5):gsub("%s", "")
                if #hex % 2 == 1 or hex:find("[^%x]") then
                    hmac_cache.err = "key preference: bad hex"
                    key = nil
                else
                    key = hex:gsub("%x%x", function(h) return string.char(tonumber(h, 16)) end)
                end
            end
            if key then hmac_cache.fn = hmac_keyed(key) end
        end
    end
    return hmac_cache.fn, hmac_cache.err
end

local function tohex(s) return (s:gsub(".", function(c) return string.format("%02x", c:byte()) end)) end

-- ----------------------------------------------------------------- MessagePack reader
-- Bounded and defensive: depth, entry counts, node count and every length are checked
-- against the bytes present before use; bin and ext types are rejected (SPEC.md 7).
-- Nodes: { t = kind, off = tvb offset, len = encoded bytes, v = value, num = number,
--          n = count, items = {...} (array) or entries = { {k=node, v=node}, ... } (map) }.
-- On error the partially decoded tree is kept (containers are linked in before they fill)
-- and ctx.err = { off = tvb offset, msg = text } is set.

local MpError = {}

local function mp_fail(ctx, pos, msg)
    ctx.err = { off = ctx.base + pos - 1, msg = msg }
    error(MpError)
end

local function mp_need(ctx, pos, k, what)
    if pos + k - 1 > ctx.n then
        mp_fail(ctx, pos, string.format("truncated %s: needs %d bytes, %d left", what, k, ctx.n - pos + 1))
    end
end

local function be(s, pos, k)
    local v = 0
    for i = pos, pos + k - 1 do v = v * 256 + s:byte(i) end
    return v
end

-- strict UTF-8 (no overlongs, surrogates or code points above U+10FFFF), as Python decodes it
local function utf8_ok(str)
    local i, n = 1, #str
    while i <= n do
        local c = str:byte(i)
        local k, lo, hi = 0, 0x80, 0xbf
        if c < 0x80 then k = 0
        elseif c >= 0xc2 and c <= 0xdf then k = 1
        elseif c >= 0xe0 and c <= 0xef then
            k = 2
            if c == 0xe0 then lo = 0xa0 elseif c == 0xed then hi = 0x9f end
        elseif c >= 0xf0 and c <= 0xf4 then
            k = 3
            if c == 0xf0 then lo = 0x90 elseif c == 0xf4 then hi = 0x8f end
        else return false end
        if i + k > n then return false end
        for j = 1, k do
            local d = str:byte(i + j)
            if j == 1 then
                if d < lo or d > hi then return false end
            elseif d < 0x80 or d > 0xbf then return false end
        end
        i = i + k + 1
    end
    return true
end

-- display-safe text: control bytes (and, in invalid UTF-8, bytes >= 0x80) as \xNN
local function printable(str, valid)
    local pat = valid and "[%z\1-\31\127\\]" or "[%z\1-\31\127-\255\\]"
    return (str:gsub(pat, function(c) return c == "\\" and "\\\\" or string.format("\\x%02x", c:byte()) end))
end

local function quote(node) return '"' .. node.s .. '"' end

local mp_value

local function mp_container(ctx, pos, start, hdr, count, kind, depth, sink)
    if depth > MAX_DEPTH then mp_fail(ctx, start, "nesting deeper than " .. MAX_DEPTH) end
    local limit = kind == "map" and MAX_MAP or MAX_ARRAY
    local node = { t = kind, off = ctx.base + start - 1, len = hdr, n = count, partial = true }
    sink(node)
    if count > limit then
        mp_fail(ctx, start, string.format("%s of %d entries > limit %d (SPEC.md 7)", kind, count, limit))
    end
    -- no early "count > bytes left" rejection: a heuristic looks at partial frames, and
    -- every element consumes at least one byte, so the loop below ends at the data's end
    if kind == "map" then
        node.entries = {}
        for _ = 1, count do
            local e = {}
            node.entries[#node.entries + 1] = e
            pos = mp_value(ctx, pos, depth + 1, function(k) e.k = k end)
            pos = mp_value(ctx, pos, depth + 1, function(v) e.v = v end)
        end
    else
        node.items = {}
        for _ = 1, count do
            pos = mp_value(ctx, pos, depth + 1, function(v) node.items[#node.items + 1] = v end)
        end
    end
    node.len = ctx.base + pos - 1 - node.off
    node.partial = nil
    return pos
end

-- decodes one value at 1-based position pos of ctx.s; calls sink(node); returns the next position
mp_value = function(ctx, pos, depth, sink)
    ctx.nodes = ctx.nodes + 1
    if ctx.nodes > MAX_NODES then mp_fail(ctx, pos, "more than " .. MAX_NODES .. " values") end
    mp_need(ctx, pos, 1, "value")
    local s, tvb = ctx.s, ctx.tvb
    local b = s:byte(pos)
    local off = ctx.base + pos - 1
    local function scalar(t, len, v, num)
        sink({ t = t, off = off, len = len, v = v, num = num })
        return pos + len
    end
    if b <= 0x7f then return scalar("uint", 1, b, b) end
    if b >= 0xe0 then return scalar("int", 1, b - 256, b - 256) end
    if b <= 0x8f then return mp_container(ctx, pos + 1, pos, 1, b - 0x80, "map", depth, sink) end
    if b <= 0x9f then return mp_container(ctx, pos + 1, pos, 1, b - 0x90, "array", depth, sink) end
    if b <= 0xbf or b == 0xd9 or b == 0xda or b == 0xdb then
        local hl, n = 1, b - 0xa0
        if b == 0xd9 then hl = 2 elseif b == 0xda then hl = 3 elseif b == 0xdb then hl = 5 end
        if hl > 1 then mp_need(ctx, pos + 1, hl - 1, "str length"); n = be(s, pos + 1, hl - 1) end
        mp_need(ctx, pos + hl, n, "str")
        local str = s:sub(pos + hl, pos + hl + n - 1)
        local node = { t = "str", off = off, len = hl + n, v = str }
        local valid = utf8_ok(str)
        node.s = printable(str, valid)
        if n > MAX_STRING then node.warn = string.format("string of %d bytes > limit %d (SPEC.md 7)", n, MAX_STRING)
        elseif not valid then node.warn = "string is not valid UTF-8" end
        sink(node)
        return pos + hl + n
    end
    if b == 0xc0 then return scalar("nil", 1, nil) end
    if b == 0xc2 then return scalar("bool", 1, false) end
    if b == 0xc3 then return scalar("bool", 1, true) end
    if b == 0xc1 then mp_fail(ctx, pos, "byte 0xc1 is never used in MessagePack") end
    if b >= 0xc4 and b <= 0xc6 then mp_fail(ctx, pos, string.format("bin type 0x%02x not allowed (SPEC.md 7)", b)) end
    if (b >= 0xc7 and b <= 0xc9) or (b >= 0xd4 and b <= 0xd8) then
        mp_fail(ctx, pos, string.format("ext type 0x%02x not allowed (SPEC.md 7)", b))
    end
    if b == 0xca then
        mp_need(ctx, pos + 1, 4, "float 32")
        local v = tvb(off + 1, 4):float()
        return scalar("float", 5, v, v)
    end
    if b == 0xcb then
        mp_need(ctx, pos + 1, 8, "float 64")
        local v = tvb(off + 1, 8):float()
        return scalar("float", 9, v, v)
    end
    if b >= 0xcc and b <= 0xcf then
        local k = 2 ^ (b - 0xcc)
        mp_need(ctx, pos + 1, k, "uint")
        if k == 8 then
            local v = tvb(off + 1, 8):uint64()
            return scalar("uint", 9, v, v:tonumber())
        end
        local v = be(s, pos + 1, k)
        return scalar("uint", 1 + k, v, v)
    end
    if b >= 0xd0 and b <= 0xd3 then
        local k = 2 ^ (b - 0xd0)
        mp_need(ctx, pos + 1, k, "int")
        if k == 8 then
            local v = tvb(off + 1, 8):int64()
            return scalar(v:tonumber() < 0 and "int" or "uint", 9, v, v:tonumber())
        end
        local v = be(s, pos + 1, k)
        if v >= 2 ^ (8 * k - 1) then v = v - 2 ^ (8 * k) end
        return scalar(v < 0 and "int" or "uint", 1 + k, v, v)
    end
    if b == 0xdc or b == 0xdd or b == 0xde or b == 0xdf then
        local k = (b == 0xdc or b == 0xde) and 2 or 4
        mp_need(ctx, pos + 1, k, "container length")
        local kind = (b <= 0xdd) and "array" or "map"
        return mp_container(ctx, pos + 1 + k, pos, 1 + k, be(s, pos + 1, k), kind, depth, sink)
    end
    mp_fail(ctx, pos, string.format("unknown MessagePack byte 0x%02x", b))
end

-- decode exactly one value from tvb[off, off+len); returns root (maybe partial), err, used bytes
local function mp_decode(tvb, off, len)
    local ctx = { tvb = tvb, base = off, s = tvb:raw(off, len), n = len, nodes = 0 }
    local root
    local ok, res = pcall(mp_value, ctx, 1, 1, function(node) root = node end)
    if not ok then
        if res ~= MpError then   -- a bug here must not hide the packet: report it as an error
            ctx.err = ctx.err or { off = off, msg = "decoder error: " .. tostring(res) }
        end
        return root, ctx.err, nil
    end
    return root, nil, res - 1
end

-- ----------------------------------------------------------------- rendering helpers
local function is_finite(x) return x == x and x ~= math.huge and x ~= -math.huge end

local function fmt_num(node)
    if node.t == "float" then
        if node.v ~= node.v then return "NaN" end
        return string.format("%.10g", node.v)
    end
    return tostring(node.v)
end

local function describe(node)
    if node == nil then return "(missing)" end
    if node.t == "str" then return quote(node) end
    if node.t == "map" then return string.format("map[%d]", node.n) end
    if node.t == "array" then return string.format("array[%d]", node.n) end
    if node.t == "nil" then return "nil" end
    return fmt_num(node)
end

local function rng(tvb, off, len)
    local n = tvb:len()
    if off >= n then return tvb(n - 1, 1) end
    if off + len > n then len = n - off end
    if len <= 0 then len = 1 end
    return tvb(off, len)
end

-- 64-bit fields take UInt64 / Int64 values; small MessagePack integers decode as numbers
local function u64(v) return type(v) == "number" and UInt64(v) or UInt64(tostring(v)) end
local function i64(v) return type(v) == "number" and Int64(v) or v end

local function node_range(tvb, node) return rng(tvb, node.off, node.len or 1) end

-- a value of any kind, generically (unknown keys; known keys of an unexpected type)
local function add_generic(tree, tvb, node, label, depth)
    depth = depth or 0
    if node == nil then return tree:add(tvb(0, 0), label .. ": (truncated)") end
    local r = node_range(tvb, node)
    local t = node.t
    local item
    if t == "uint" then item = tree:add(F.v_uint, r, u64(node.v), label .. ": " .. tostring(node.v) .. " (uint)")
    elseif t == "int" then item = tree:add(F.v_int, r, i64(node.v), label .. ": " .. tostring(node.v) .. " (int)")
    elseif t == "float" then item = tree:add(F.v_float, r, node.v, label .. ": " .. fmt_num(node) .. " (float)")
    elseif t == "str" then item = tree:add(F.v_str, r, node.s, label .. ": " .. quote(node))
    elseif t == "bool" then item = tree:add(F.v_bool, r, node.v, label .. ": " .. tostring(node.v))
    elseif t == "nil" then item = tree:add(F.v_nil, r); item:set_text(label .. ": nil")
    elseif t == "array" then
        item = tree:add(F.v_array, r, node.n, label .. string.format(": array[%d]", node.n))
        for i, v in ipairs(node.items or {}) do add_generic(item, tvb, v, string.format("[%d]", i - 1), depth + 1) end
    elseif t == "map" then
        item = tree:add(F.v_map, r, node.n, label .. string.format(": map[%d]", node.n))
        for _, e in ipairs(node.entries or {}) do
            local kl = e.k and (e.k.t == "str" and e.k.s or describe(e.k)) or "?"
            add_generic(item, tvb, e.v, kl, depth + 1)
        end
    end
    if node.warn then item:add_proto_expert_info(E.malformed, node.warn) end
    return item
end

local function element_names(spec, n)
    local names = spec.names
    if names == "joints" then names = JOINTS[n]
    elseif names == "actuators" then names = (n == 5) and ACTUATORS or nil end
    return names
end

-- check a number against the field's rule; returns an error text or nil
local function range_problem(spec, node)
    local x = node.num
    if spec.check == "rate" and not (x > 0 and x <= MAX_RATE) then return "rate outside 0 < r <= 10 kHz" end
    if spec.check == "pos" and not (x > 0) then return "must be > 0" end
    if spec.check == "port" and not (x >= 1 and x <= 65535) then return "port outside 1..65535" end
    if spec.check == "nonzero" and x == 0 then return "must not be 0" end
    if spec.check == "oprate" and not (math.abs(x) <= 10) then return "|rate| > 10 m/s" end
    if spec.check == "frame" and not (x == 0 or x == 1 or x == 2) then return "frame not 0, 1 or 2" end
    if spec.check == "unit" and not (x >= 0 and x <= 1) then return "outside [0, 1]" end
    return nil
end

local function bad(item, text) item:add_proto_expert_info(E.bad_value, text) end

-- one known field; returns the item and a summary value (for the Info column)
local function add_known(tree, tvb, msg, spec, node)
    local key, kind = spec[1], spec[2]
    local r = node_range(tvb, node)
    local unit = spec.unit and (" " .. spec.unit) or ""
    if kind == "float" then
        if node.t ~= "float" and node.t ~= "uint" and node.t ~= "int" then
            local it = add_generic(tree, tvb, node, key)
            bad(it, key .. ": expected a number, got " .. node.t .. " (bad_type)")
            return it
        end
        local it = tree:add(spec.field, r, node.num, key .. ": " .. fmt_num(node) .. unit)
        if node.t ~= "float" then it:append_text(" (integer on the wire)") end
        if not is_finite(node.num) then bad(it, key .. ": not finite (non_finite)")
        else local p = range_problem(spec, node); if p then bad(it, key .. ": " .. p .. " (out_of_range)") end end
        return it, fmt_num(node)
    elseif kind == "uint" then
        if node.t ~= "uint" then
            local it = add_generic(tree, tvb, node, key)
            bad(it, key .. (node.t == "int" and ": negative (out_of_range)" or (": expected uint, got " .. node.t .. " (bad_type)")))
            return it
        end
        local shown = spec.hex and ("0x" .. u64(node.v):tohex()) or tostring(node.v)
        local it = tree:add(spec.field, r, u64(node.v), key .. ": " .. shown .. unit)
        local p = range_problem(spec, node)
        if p then bad(it, key .. ": " .. p .. " (out_of_range)") end
        if spec.bits then
            local names = {}
            local v = node.num
            for i, b in ipairs(spec.bits) do
                local set = math.floor(v / b[1]) % 2 == 1
                if set then names[#names + 1] = b[2] end
                it:add(spec.bitfields[i], r, set)
            end
            it:append_text(#names > 0 and (" (" .. table.concat(names, ", ") .. ")") or " (none)")
        end
        return it, shown
    elseif kind == "bool" then
        if node.t ~= "bool" then
            local it = add_generic(tree, tvb, node, key)
            bad(it, key .. ": expected bool, got " .. node.t .. " (bad_type)")
            return it
        end
        local it = tree:add(spec.field, r, node.v, key .. ": " .. tostring(node.v))
        return it, tostring(node.v)
    elseif kind == "str" then
        if node.t ~= "str" then
            local it = add_generic(tree, tvb, node, key)
            bad(it, key .. ": expected str, got " .. node.t .. " (bad_type)")
            return it
        end
        local it = tree:add(spec.field, r, node.s, key .. ": " .. quote(node))
        if node.warn then it:add_proto_expert_info(E.malformed, node.warn) end
        if spec.check == "oneof" and not spec.values[node.v] then
            -- the session layer refuses it (out_of_range), the frame decoder does not
            it:add_proto_expert_info(E.unexpected_value, key .. ": not a value SPEC.md lists")
        end
        return it, node.v
    else -- vec, strlist
        if node.t ~= "array" then
            local it = add_generic(tree, tvb, node, key)
            bad(it, key .. ": expected array, got " .. node.t .. " (bad_type)")
            return it
        end
        local n = node.n
        local items = node.items or {}
        local parts = {}
        local it = tree:add(r, string.format("%s [%d]", key, n))
        local names = kind == "vec" and element_names(spec, n) or nil
        for i, el in ipairs(items) do
            local er = node_range(tvb, el)
            local label = string.format("%s[%d]", key, i - 1)
            if kind == "vec" then
                if el.t == "float" or el.t == "uint" or el.t == "int" then
                    local nm, u = names and names[i], spec.unit
                    if type(nm) == "table" then nm, u = nm[1], nm[2] end
                    if spec.names == "joints" and nm then u = JOINT_UNITS[nm] .. (spec.rate and "/s" or "") end
                    local e = it:add(spec.field, er, el.num, label .. (nm and (" " .. nm) or "") .. ": " .. fmt_num(el) ..
                        (u and (" " .. u) or ""))
                    if not is_finite(el.num) then bad(e, label .. ": not finite (non_finite)")
                    elseif spec.check == "oprate" and math.abs(el.num) > 10 then bad(e, label .. ": |rate| > 10 m/s (out_of_range)") end
                    parts[#parts + 1] = string.format("%.4g", el.num)
                else
                    bad(add_generic(it, tvb, el, label), label .. ": expected a number, got " .. el.t .. " (bad_type)")
                end
            else
                if el.t == "str" then
                    local e = it:add(spec.field, er, el.s, label .. ": " .. quote(el))
                    if el.warn then e:add_proto_expert_info(E.malformed, el.warn) end
                    parts[#parts + 1] = el.v
                else
                    bad(add_generic(it, tvb, el, label), label .. ": expected str, got " .. el.t .. " (bad_type)")
                end
            end
        end
        it:append_text(": " .. table.concat(parts, ", ") .. (spec.unit and (" " .. spec.unit) or ""))
        if node.partial then it:append_text(string.format(" ... (truncated: %d of %d)", #items, n)) end
        it:append_text("  (" .. spec.desc .. ")")
        local maxn = spec.max or (kind == "strlist" and MAX_LIST) or MAX_ARRAY
        if spec.len and n ~= spec.len then
            bad(it, string.format("%s: length %d, expected %d (bad_length)", key, n, spec.len))
        elseif n < 1 or n > maxn then
            bad(it, string.format("%s: length %d outside 1..%d (bad_length)", key, n, maxn))
        end
        return it, n
    end
end

-- the body map of message `msg` (a SCHEMAS key, or nil for an unknown type)
local function add_body(tree, tvb, msg, root, skip_type)
    local known = msg and KNOWN[msg] or nil
    local seen, summary = {}, {}
    for _, e in ipairs(root.entries or {}) do
        local k, v = e.k, e.v
        if k == nil then break end
        if k.warn then tree:add(node_range(tvb, k), "key: " .. quote(k)):add_proto_expert_info(E.malformed, k.warn) end
        if k.t ~= "str" then
            local it = add_generic(tree, tvb, v, "key " .. describe(k))
            it:add_proto_expert_info(E.malformed, "map key is not a string: " .. describe(k))
        elseif skip_type and k.v == "type" then
            -- shown as kbcp.frame.type by the caller
        elseif v == nil then
            tree:add(node_range(tvb, k), k.s .. ": (truncated)")
            seen[k.v] = true
        elseif known and known[k.v] then
            if seen[k.v] then
                tree:add(node_range(tvb, k), k.s .. ": duplicate key"):add_proto_expert_info(E.duplicate_key,
                    "duplicate key " .. k.s .. " (a Python peer keeps the last)")
            end
            seen[k.v] = true
            local _, short = add_known(tree, tvb, msg, known[k.v], v)
            summary[k.v] = short
        else
            seen[k.v] = true
            local it = add_generic(tree, tvb, v, k.s)
            it:prepend_text("[unknown key] ")
            it:add(F.unknown_key, node_range(tvb, k), k.s):set_generated()
            it:add_proto_expert_info(E.unknown_field, string.format("key %s is not in SPEC.md v1 for %s",
                quote(k), msg or "this message"))
        end
    end
    if known and not root.partial then
        for _, spec in ipairs(SCHEMAS[msg].fields) do
            if not spec.opt and not seen[spec[1]] then
                tree:add_proto_expert_info(E.missing_field, string.format("%s: required field %s missing (missing_field)", msg, spec[1]))
            end
        end
        if msg == "STATE" and summary.q and summary.qd and summary.q ~= summary.qd then
            tree:add_proto_expert_info(E.bad_value, "qd length differs from q length (bad_length)")
        end
    end
    return summary
end

-- decode + render a body region; returns root (or nil) and the summary table
local function dissect_body(tree, tvb, off, len, msg, skip_type)
    if len <= 0 then
        tree:add_proto_expert_info(E.malformed, "empty body: expected one MessagePack map (malformed)")
        return nil, {}
    end
    local bt = tree:add(F.body, tvb(off, len))
    local root, err, used = mp_decode(tvb, off, len)
    local summary = {}
    if root and root.t == "map" then
        bt:set_text(string.format("Body: MessagePack map, %d entries, %d bytes", root.n, len))
        summary = add_body(bt, tvb, msg, root, skip_type)
    elseif root then
        bt:set_text(string.format("Body: MessagePack %s, %d bytes", root.t, len))
        add_generic(bt, tvb, root, "value")
        bt:add_proto_expert_info(E.malformed, "body is a MessagePack " .. root.t .. ", expected one map (malformed)")
    end
    if err then
        local eoff = math.min(err.off, off + len - 1)
        bt:add(rng(tvb, eoff, off + len - eoff), "MessagePack error: " .. err.msg)
          :add_proto_expert_info(E.malformed, "MessagePack: " .. err.msg .. " (malformed)")
    elseif used and used < len then
        bt:add(tvb(off + used, len - used), string.format("%d trailing bytes after the map", len - used))
          :add_proto_expert_info(E.malformed, string.format("%d trailing bytes after the body's map (malformed)", len - used))
    end
    return root, summary
end

-- tag item; `signed` is the Lua string the tag covers (domain excluded)
local function add_tag(tree, tvb, toff, domain, signed)
    local ti = tree:add(F.tag, tvb(toff, TAG_BYTES))
    local fn, err = current_hmac()
    if fn then
        local expected = fn(domain .. signed):sub(1, TAG_BYTES)
        local good = expected == tvb:raw(toff, TAG_BYTES)
        ti:add(F.tag_good, tvb(toff, TAG_BYTES), good):set_generated()
        ti:add(F.tag_status, tvb(toff, TAG_BYTES), good and "good" or "bad"):set_generated()
        if good then
            ti:append_text(" [verified]")
        else
            ti:append_text(" [BAD]")
            ti:add(F.tag_expected, tvb(toff, TAG_BYTES), expected):set_generated()
            ti:add_proto_expert_info(E.bad_tag, "HMAC tag does not verify with the configured key (bad_tag)")
        end
    else
        local why = err or "not verified: no key preference set (kbcp.key)"
        ti:add(F.tag_status, tvb(toff, TAG_BYTES), why):set_generated()
        ti:append_text(" [" .. why .. "]")
    end
end

local function note_missing_tag(tree)
    if current_hmac() then
        tree:add_proto_expert_info(E.missing_tag, "untagged, but a key is configured (missing_tag)")
    end
end

-- ----------------------------------------------------------------- Info column (one packet may hold several frames)
local info = { frame = -1, parts = {} }
local function set_info(pinfo, text)
    if info.frame ~= pinfo.number then info.frame, info.parts = pinfo.number, {} end
    info.parts[#info.parts + 1] = text
    pinfo.cols.protocol = "KBCP"
    pinfo.cols.info = table.concat(info.parts, " | ")
end

-- ----------------------------------------------------------------- UDP datagrams (SPEC.md 3)
local function dissect_datagram(tvb, pinfo, tree)
    local n = tvb:len()
    local t = tree:add(kbcp, tvb(), "KBCP datagram")
    if n < 4 or tvb:raw(0, 4) ~= MAGIC then
        t:add_proto_expert_info(E.malformed, "datagram does not start with KBCP (bad_magic)")
        set_info(pinfo, "not KBCP (bad_magic)")
        return n
    end
    t:add(F.magic, tvb(0, 4))
    if n < HEADER_BYTES then
        t:add_proto_expert_info(E.malformed, string.format("%d bytes < 34-byte header (truncated)", n))
        set_info(pinfo, "truncated datagram")
        return n
    end
    local version = tvb(4, 1):uint()
    local mtype = tvb(5, 1):uint()
    local flags = tvb(6, 2):uint()
    local sid = tvb(8, 8):uint64()
    local seq = tvb(16, 8):uint64()
    local tns = tvb(24, 8):int64()
    local blen = tvb(32, 2):uint()
    local name = DGRAM_TYPES[mtype]
    local tagged = flags % 2 == 1

    local vi = t:add(F.version, tvb(4, 1))
    if version ~= 1 then vi:add_proto_expert_info(E.header, "version " .. version .. ", this dissector knows 1 (unsupported_version)") end
    local ty = t:add(F.type, tvb(5, 1))
    if not name then ty:add_proto_expert_info(E.header, "datagram type " .. mtype .. " (unknown_type)") end
    local fi = t:add(F.flags, tvb(6, 2))
    fi:add(F.flags_tagged, tvb(6, 2))
    fi:add(F.flags_reserved, tvb(6, 2))
    if flags >= 2 then fi:add_proto_expert_info(E.header, string.format("reserved header flags set: 0x%04x (out_of_range)", flags)) end
    local si = t:add(F.session_id, tvb(8, 8))
    if sid == UInt64(0) then si:add_proto_expert_info(E.header, "session id 0 (bad_session)") end
    local qi = t:add(F.seq, tvb(16, 8))
    if seq == UInt64(0) then qi:add_proto_expert_info(E.header, "seq 0 (out_of_range)") end
    local ti = t:add(F.send_time_ns, tvb(24, 8))
    if tns < Int64(0) then ti:add_proto_expert_info(E.header, "send_time_ns < 0 (out_of_range)") end
    t:add(F.body_len, tvb(32, 2))
    local gen = t:add(F.message, tvb(5, 1), name or ("type " .. mtype))
    gen:set_generated()

    local expected = HEADER_BYTES + blen + (tagged and TAG_BYTES or 0)
    local body_avail = math.min(blen, n - HEADER_BYTES)
    if n > MAX_DATAGRAM then
        t:add_proto_expert_info(E.malformed, string.format("%d bytes > 1400 (oversized)", n))
    end
    if n < expected then
        t:add_proto_expert_info(E.malformed, string.format("%d bytes < declared %d (truncated)", n, expected))
    elseif n > expected then
        t:add(tvb(expected, n - expected), string.format("%d trailing bytes", n - expected))
         :add_proto_expert_info(E.malformed, string.format("%d trailing bytes after the datagram (malformed)", n - expected))
    end

    local summary = {}
    if body_avail > 0 then
        local _
        _, summary = dissect_body(t, tvb, HEADER_BYTES, body_avail, name, false)
    else
        t:add_proto_expert_info(E.malformed, "no body (malformed)")
    end
    if tagged then
        local domain = (mtype == 3 or mtype == 4) and DOMAIN_OP or DOMAIN_UDP
        if n >= expected then add_tag(t, tvb, HEADER_BYTES + blen, domain, tvb:raw(0, HEADER_BYTES + blen)) end
    else
        note_missing_tag(t)
    end

    local text = string.format("%s seq=%s sid=0x%s", name or ("type " .. mtype), tostring(seq), sid:tohex())
    if name == "STATE" and summary.t then text = text .. " t=" .. summary.t end
    if name == "COMMAND" and summary.echo_seq then text = text .. " echo_seq=" .. summary.echo_seq end
    t:append_text(": " .. text)
    set_info(pinfo, text)
    return n
end

-- ----------------------------------------------------------------- TCP session frames (SPEC.md 4)
local function dissect_frame(tvb, pinfo, tree)
    local n = tvb:len()
    local L = tvb(0, 4):uint()
    local t = tree:add(kbcp, tvb(), "KBCP session frame")
    local li = t:add(F.frame_length, tvb(0, 4))
    if L > MAX_FRAME then
        li:add_proto_expert_info(E.malformed, string.format("frame length %d > 65536 (oversized): the receiver closes the session", L))
        set_info(pinfo, "oversized frame")
        return n
    end
    if L < 2 then
        li:add_proto_expert_info(E.malformed, string.format("frame length %d < 2 (truncated)", L))
        set_info(pinfo, "short frame")
        return n
    end
    local flags = tvb(4, 1):uint()
    local fi = t:add(F.frame_flags, tvb(4, 1))
    fi:add(F.frame_flags_tagged, tvb(4, 1))
    fi:add(F.frame_flags_reserved, tvb(4, 1))
    if flags >= 2 then fi:add_proto_expert_info(E.header, string.format("reserved frame flags set: 0x%02x (out_of_range)", flags)) end
    local tagged = flags % 2 == 1
    local blen = L - 1 - (tagged and TAG_BYTES or 0)
    if blen < 1 then
        t:add_proto_expert_info(E.malformed, "frame too short for its tag and a body (truncated)")
        set_info(pinfo, "short frame")
        return n
    end

    -- peek the type (decoding is cheap), then render the body with that type's schema
    local peek = mp_decode(tvb, 5, blen)
    local tnode
    for _, e in ipairs(peek and peek.t == "map" and peek.entries or {}) do
        if e.k and e.k.t == "str" and e.k.v == "type" then tnode = e.v; break end
    end
    local mtype = tnode and tnode.t == "str" and tnode.s or nil
    local msg = mtype and SCHEMAS[mtype] and mtype or nil

    local label
    if tnode then
        local r = node_range(tvb, tnode)
        if mtype then
            t:add(F.frame_type, r, mtype)
            t:add(F.message, r, mtype):set_generated()
            if not msg then
                t:add_proto_expert_info(E.unknown_type, string.format("session message type \"%s\" is not in SPEC.md v1 (unknown_type)", mtype))
            end
            label = mtype
        else
            bad(add_generic(t, tvb, tnode, "type"), "frame.type is not a string (bad_type)")
        end
    elseif peek and peek.t == "map" and not peek.partial then
        t:add_proto_expert_info(E.missing_field, "frame has no type key (missing_field)")
    end
    local _, summary = dissect_body(t, tvb, 5, blen, msg, true)
    if tagged then
        add_tag(t, tvb, 5 + blen, DOMAIN_TCP, tvb:raw(4, 1 + blen))
    else
        note_missing_tag(t)
    end

    local text = label or "frame"
    if mtype == "ACCEPT" and summary.answers then text = text .. "(answers=" .. summary.answers .. ")"
    elseif (mtype == "STOP" or mtype == "ERROR" or mtype == "REJECT") and summary.reason then text = text .. "(" .. summary.reason .. ")"
    elseif mtype == "CONFIGURE" and summary.mode then text = text .. "(" .. summary.mode .. ")"
    elseif mtype == "HEARTBEAT" and summary.counter then text = text .. "(" .. summary.counter .. ")" end
    t:append_text(": " .. text)
    set_info(pinfo, text)
    return n
end

local function frame_len(tvb, pinfo, offset)
    local L = tvb(offset, 4):uint()
    if L > MAX_FRAME then return tvb:len() - offset end   -- shown as oversized; do not buffer it
    return 4 + L
end

local function dissect_session(tvb, pinfo, tree)
    dissect_tcp_pdus(tvb, tree, 4, frame_len, dissect_frame, true)
    return tvb:len()
end

-- ----------------------------------------------------------------- entry points
local PT_TCP = 2   -- pinfo.port_type values (epan port_type enum)

function kbcp.dissector(tvb, pinfo, tree)
    if pinfo.port_type == PT_TCP then return dissect_session(tvb, pinfo, tree) end
    return dissect_datagram(tvb, pinfo, tree)
end

local function heur_udp(tvb, pinfo, tree)
    if tvb:len() < HEADER_BYTES or tvb:raw(0, 4) ~= MAGIC then return false end
    dissect_datagram(tvb, pinfo, tree)
    return true
end

-- a plausible frame start: length, flags, and a MessagePack map with a "type" key whose
-- value is a string (the key may be anywhere among the bytes this segment holds)
local function looks_like_frame(tvb)
    local n = tvb:len()
    if n < 6 then return false end
    local L = tvb(0, 4):uint()
    if L < 2 or L > MAX_FRAME then return false end
    local flags = tvb(4, 1):uint()
    if flags > 1 then return false end
    local b = tvb(5, 1):uint()
    if not ((b >= 0x80 and b <= 0x8f) or b == 0xde or b == 0xdf) then return false end
    local avail = math.min(n - 5, L - 1 - (flags == 1 and TAG_BYTES or 0))
    if avail < 1 then return false end
    local root = mp_decode(tvb, 5, avail)
    for _, e in ipairs(root and root.t == "map" and root.entries or {}) do
        if e.k and e.k.t == "str" and e.k.v == "type" then
            local v = e.v
            if v and v.t == "str" then return true end
            -- value cut off by the segment end: accept a str marker
            local vpos = e.k.off + e.k.len
            if v == nil and vpos < tvb:len() then
                local vb = tvb(vpos, 1):uint()
                return (vb >= 0xa0 and vb <= 0xbf) or vb == 0xd9
            end
            return false
        end
    end
    return false
end

local function heur_tcp(tvb, pinfo, tree)
    if not looks_like_frame(tvb) then return false end
    pinfo.conversation = kbcp     -- the rest of this connection, without guessing again
    dissect_session(tvb, pinfo, tree)
    return true
end

kbcp:register_heuristic("udp", heur_udp)
kbcp:register_heuristic("tcp", heur_tcp)

local ports = { tcp = 0, udp = 0 }
local function register_ports()
    local tcp_t, udp_t = DissectorTable.get("tcp.port"), DissectorTable.get("udp.port")
    if ports.tcp ~= 0 then tcp_t:remove(ports.tcp, kbcp) end
    if ports.udp ~= 0 then udp_t:remove(ports.udp, kbcp) end
    ports.tcp, ports.udp = kbcp.prefs.session_port, kbcp.prefs.data_port
    if ports.tcp ~= 0 then tcp_t:add(ports.tcp, kbcp) end
    if ports.udp ~= 0 then udp_t:add(ports.udp, kbcp) end
end

function kbcp.prefs_changed() register_ports() end

function kbcp.init() info.frame, info.parts = -1, {} end

register_ports()
