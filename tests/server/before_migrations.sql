-- The schema of a file densepack wrote before it had migrations (Base.metadata.create_all at
-- 23cc090), as sqlite3's .schema read it: tests/server/test_migrations.py starts from it.
CREATE TABLE orders (
	id INTEGER NOT NULL, 
	items JSON NOT NULL, 
	sequencing VARCHAR(20) NOT NULL, 
	mode VARCHAR(20) NOT NULL, 
	status VARCHAR(20) NOT NULL, 
	detail VARCHAR NOT NULL, 
	summary JSON, 
	created_at DATETIME NOT NULL, 
	updated_at DATETIME NOT NULL, 
	PRIMARY KEY (id)
);
CREATE TABLE plans (
	id INTEGER NOT NULL, 
	order_id INTEGER NOT NULL, 
	k INTEGER NOT NULL, 
	feasible BOOLEAN NOT NULL, 
	"plan" JSON NOT NULL, 
	created_at DATETIME NOT NULL, 
	PRIMARY KEY (id), 
	FOREIGN KEY(order_id) REFERENCES orders (id)
);
CREATE INDEX ix_plans_order_id ON plans (order_id);
CREATE TABLE placements (
	id INTEGER NOT NULL, 
	order_id INTEGER NOT NULL, 
	k INTEGER NOT NULL, 
	record JSON NOT NULL, 
	created_at DATETIME NOT NULL, 
	PRIMARY KEY (id), 
	FOREIGN KEY(order_id) REFERENCES orders (id)
);
CREATE INDEX ix_placements_order_id ON placements (order_id);
CREATE TABLE events (
	id INTEGER NOT NULL, 
	order_id INTEGER, 
	type VARCHAR(20) NOT NULL, 
	payload JSON NOT NULL, 
	created_at DATETIME NOT NULL, 
	PRIMARY KEY (id), 
	FOREIGN KEY(order_id) REFERENCES orders (id)
);
CREATE INDEX ix_events_order_id ON events (order_id);
