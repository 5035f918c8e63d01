-- wrk script: POST the request file named by REQUEST (default examples/request.json).
local f = assert(io.open(os.getenv("REQUEST") or "examples/request.json", "r"))
wrk.method = "POST"
wrk.body = f:read("*a")
f:close()
wrk.headers["Content-Type"] = "application/json"
